# phase NAME COMMAND...: a progress line, the command, then how long it took: wall-clock seconds
# and the CPU seconds of its processes (user + system, from /proc), so that a run on a busy
# machine can still be compared with another (sourced by the setup, test and quickstart scripts).
# With PHASE_SUMMARY naming a file, each finished phase also appends "NAME<TAB>wall<TAB>CPU" to it.
phase() {
  local name=$1 start=$SECONDS me=$BASHPID cpu0 cpu
  shift
  cpu0=$(_phase_cpu "$me")
  echo "==> $name"
  "$@"
  cpu=$(_phase_cpu "$me")
  if [ -n "$cpu0" ] && [ -n "$cpu" ]; then
    cpu=$(((cpu - cpu0) / $(getconf CLK_TCK)))
    echo "    $name: $((SECONDS - start)) s (CPU $cpu s)"
  else
    cpu=
    echo "    $name: $((SECONDS - start)) s"
  fi
  if [ -n "${PHASE_SUMMARY:-}" ]; then
    printf '%s\t%s\t%s\n' "$name" "$((SECONDS - start))" "$cpu" >>"$PHASE_SUMMARY"
  fi
}

# _phase_cpu PID: CPU time (clock ticks) of PID's finished (waited-for) children; empty where
# there is no /proc.
_phase_cpu() {
  local f
  [ -r "/proc/$1/stat" ] || return 0
  # The second field, (comm), may hold spaces: drop everything up to its closing parenthesis.
  read -r -a f <<<"$(sed 's/^.*) //' "/proc/$1/stat")"
  # Fields 16 and 17 of stat (cutime, cstime) are f[13] and f[14] once pid and comm are gone.
  echo $((f[13] + f[14]))
}
