# phase NAME COMMAND...: a progress line, the command, then how long it took (sourced by the
# setup and quickstart scripts).
phase() {
  local name=$1 start=$SECONDS
  shift
  echo "==> $name"
  "$@"
  echo "    $name: $((SECONDS - start)) s"
}
