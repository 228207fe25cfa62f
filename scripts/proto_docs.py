"""Generate the book's API chapter (docs/api.md) from the comments of proto/uav_env/v1/*.proto.

    python scripts/proto_docs.py                 # rewrite docs/api.md
    python scripts/proto_docs.py --out DIR/x.md  # write elsewhere (the test compares the two)
    python scripts/proto_docs.py --check         # exit 1 if docs/api.md is not up to date

It needs grpcio-tools (the client's `[dev]` extra): `grpc_tools.protoc` compiles the protos
into a FileDescriptorSet with `--include_source_info`, and the comments are read from its
`source_code_info`. Every service RPC, message, field (type, number, comment) and enum value
(number, comment) gets a heading with a stable anchor: `#UavEnv.Step`, `#StepRequest`,
`#StepRequest.actions`, `#AutoresetMode.AUTORESET_MODE_NEXT_STEP`. The output depends on the
protos alone (no dates, no versions), so clients/python/tests/test_docs.py can fail when a
proto comment changed without regenerating the page.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PROTO_ROOT = REPO / "proto"
PROTO_DIR = PROTO_ROOT / "uav_env" / "v1"
OUT = REPO / "docs" / "api.md"

# Field numbers of descriptor.proto, the keys of SourceCodeInfo.Location.path.
FILE_MESSAGE, FILE_ENUM, FILE_SERVICE, FILE_SYNTAX = 4, 5, 6, 12
MESSAGE_FIELD, MESSAGE_NESTED, MESSAGE_ENUM = 2, 3, 4
ENUM_VALUE = 2
SERVICE_METHOD = 2

_TYPE_MESSAGE, _TYPE_ENUM = 11, 14
_LABEL_REPEATED = 3


def descriptor_set():
    """Compiles every proto of proto/uav_env/v1 and returns the FileDescriptorSet."""
    from google.protobuf import descriptor_pb2
    from grpc_tools import protoc

    protos = sorted(PROTO_DIR.glob("*.proto"))
    if not protos:
        raise RuntimeError(f"no .proto files under {PROTO_DIR}")
    import_root = Path(protoc.__file__).parent / "_proto"  # google/protobuf/*.proto
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "set.pb"
        rc = protoc.main(
            [
                "grpc_tools.protoc",
                f"-I{PROTO_ROOT}",
                f"-I{import_root}",
                f"--descriptor_set_out={out}",
                "--include_source_info",
                *(str(p.relative_to(PROTO_ROOT)) for p in protos),
            ]
        )
        if rc != 0:
            raise RuntimeError(f"protoc failed with exit code {rc}")
        fds = descriptor_pb2.FileDescriptorSet()
        fds.ParseFromString(out.read_bytes())
    return fds


def _clean(comment: str) -> str:
    """A proto comment as text: the one space after `//` removed, trailing blank lines cut."""
    lines = [line[1:] if line.startswith(" ") else line for line in comment.split("\n")]
    return "\n".join(lines).strip("\n")


_CODE = re.compile(r"(`[^`]*`)")
_SPECIAL = re.compile(r"([\\*\[\]#])")


def markdown(text: str) -> str:
    """Proto comment text as Markdown that renders as written.

    Backtick spans stay code; elsewhere Markdown's specials are escaped (so `*_UNSPECIFIED`,
    `[A, U]` and `/proc/<pid>` read as they do in the proto), and a `- ` list that follows a
    paragraph line gets the blank line Python-Markdown needs before a list.
    """
    out = []
    in_list = False
    for line in text.split("\n"):
        parts = _CODE.split(line)
        for i in range(0, len(parts), 2):
            part = _SPECIAL.sub(r"\\\1", parts[i])
            parts[i] = part.replace("<", "&lt;").replace(">", "&gt;")
        rendered = "".join(parts)
        if not line.strip():
            in_list = False
        elif line.startswith("- "):
            if not in_list and out and out[-1]:
                out.append("")  # a list needs a blank line before it
            in_list = True
        elif in_list and not line.startswith(" "):
            out.append("")  # the paragraph after a list
            in_list = False
        out.append(rendered)
    return "\n".join(out)


class Comments:
    """The leading (and trailing) comment of every element of one file, by location path."""

    def __init__(self, file):
        self.by_path = {}
        self.detached = {}
        self.line = {}
        for loc in file.source_code_info.location:
            path = tuple(loc.path)
            self.line.setdefault(path, loc.span[0])
            text = "\n\n".join(
                _clean(c)
                for c in (loc.leading_comments, loc.trailing_comments)
                if c.strip()
            )
            if text:
                self.by_path[path] = text
            if loc.leading_detached_comments:
                self.detached[path] = [_clean(c) for c in loc.leading_detached_comments]

    def get(self, *path: int) -> str:
        return self.by_path.get(tuple(path), "")

    def header(self) -> str:
        """The file's opening comment (before `syntax`), without its copyright line."""
        blocks = self.detached.get((FILE_SYNTAX,), [])
        text = "\n\n".join(blocks)
        lines = [line for line in text.split("\n") if not line.startswith("Copyright")]
        return "\n".join(lines).strip("\n")


class Writer:
    def __init__(self, package: str):
        self.package = package
        self.lines: list[str] = []

    def add(self, *lines: str) -> None:
        self.lines.extend(lines)

    def comment(self, text: str) -> None:
        if text:
            self.add(markdown(text), "")

    def type_ref(self, type_name: str) -> str:
        """A link to a message or enum of this package, or the qualified name in code."""
        name = type_name.lstrip(".")
        prefix = self.package + "."
        if name.startswith(prefix):
            short = name[len(prefix) :]
            return f"[`{short}`](#{short})"
        return f"`{name}`"


def field_type(w: Writer, field) -> str:
    if field.type in (_TYPE_MESSAGE, _TYPE_ENUM):
        kind = w.type_ref(field.type_name)
    else:
        from google.protobuf.descriptor_pb2 import FieldDescriptorProto

        kind = f"`{FieldDescriptorProto.Type.Name(field.type).removeprefix('TYPE_').lower()}`"
    if field.label == _LABEL_REPEATED:
        return f"`repeated` {kind}"
    if field.proto3_optional:
        return f"`optional` {kind}"
    return kind


def write_enum(
    w: Writer, c: Comments, enum, path: tuple[int, ...], scope: str, level: str
):
    name = f"{scope}{enum.name}"
    w.add(f"{level} enum `{name}` {{#{name}}}", "")
    w.comment(c.get(*path))
    for i, value in enumerate(enum.value):
        w.add(f"{level}# `{value.name}` = {value.number} {{#{name}.{value.name}}}", "")
        w.comment(c.get(*path, ENUM_VALUE, i))


def write_message(
    w: Writer, c: Comments, msg, path: tuple[int, ...], scope: str, level: str
):
    name = f"{scope}{msg.name}"
    w.add(f"{level} message `{name}` {{#{name}}}", "")
    w.comment(c.get(*path))
    if not msg.field:
        w.add("No fields.", "")
    real_oneofs = [o.name for o in msg.oneof_decl]
    for i, field in enumerate(msg.field):
        w.add(f"{level}# `{field.name}` {{#{name}.{field.name}}}", "")
        facts = [field_type(w, field), f"field {field.number}"]
        if field.HasField("oneof_index") and not field.proto3_optional:
            facts.append(f"one of `{real_oneofs[field.oneof_index]}`")
        w.add(" · ".join(facts), "")
        w.comment(c.get(*path, MESSAGE_FIELD, i))
    for i, nested in enumerate(msg.nested_type):
        if not nested.options.map_entry:
            write_message(w, c, nested, (*path, MESSAGE_NESTED, i), f"{name}.", level)
    for i, enum in enumerate(msg.enum_type):
        write_enum(w, c, enum, (*path, MESSAGE_ENUM, i), f"{name}.", level)


def write_service(w: Writer, c: Comments, service, path: tuple[int, ...]):
    w.add(f"### service `{service.name}` {{#{service.name}}}", "")
    w.comment(c.get(*path))
    for i, rpc in enumerate(service.method):
        stream_in = "stream " if rpc.client_streaming else ""
        stream_out = "stream " if rpc.server_streaming else ""
        w.add(f"#### `{rpc.name}` {{#{service.name}.{rpc.name}}}", "")
        w.add(
            f"`rpc {rpc.name}` ({stream_in}{w.type_ref(rpc.input_type)}) returns "
            f"({stream_out}{w.type_ref(rpc.output_type)})",
            "",
        )
        w.comment(c.get(*path, SERVICE_METHOD, i))


def render(fds) -> str:
    files = sorted(fds.file, key=lambda f: (not f.service, f.name))
    package = files[0].package
    w = Writer(package)
    w.add(
        "<!-- Generated by scripts/proto_docs.py from proto/uav_env/v1/*.proto; do not edit."
        " Regenerate with: python scripts/proto_docs.py -->",
        "",
        f"# API reference (`{package}`)",
        "",
        "This page is generated from the comments of the protocol files in",
        "`proto/uav_env/v1/`, so it says exactly what the protocol says. Each RPC, message,",
        "field and enum value has a stable anchor: `api.md#UavEnv.Step`, `api.md#StepRequest`,",
        "`api.md#StepRequest.actions`, `api.md#AutoresetMode.AUTORESET_MODE_NEXT_STEP`.",
        "For an overview of the calls, with the errors and examples, see [Concepts](concepts.md)",
        "and [Calling it with grpcurl](servers.md#calling-it-with-grpcurl).",
        "",
        "Files:",
        "",
    )
    for f in files:
        w.add(f"- [`{f.name}`](#{_file_anchor(f.name)})")
    w.add("")
    for f in files:
        c = Comments(f)
        w.add(f"## `{f.name}` {{#{_file_anchor(f.name)}}}", "")
        w.comment(c.header())
        for i, service in enumerate(f.service):
            write_service(w, c, service, (FILE_SERVICE, i))
        # Messages and enums in the order the file declares them.
        decls = [(FILE_MESSAGE, i, m) for i, m in enumerate(f.message_type)]
        decls += [(FILE_ENUM, i, e) for i, e in enumerate(f.enum_type)]
        for kind, i, decl in sorted(decls, key=lambda d: c.line.get((d[0], d[1]), 0)):
            write = write_message if kind == FILE_MESSAGE else write_enum
            write(w, c, decl, (kind, i), "", "###")
    while w.lines and not w.lines[-1]:
        w.lines.pop()
    return "\n".join(w.lines) + "\n"


def _file_anchor(name: str) -> str:
    return "file-" + Path(name).stem.replace("_", "-")


def generate(out: Path = OUT) -> str:
    text = render(descriptor_set())
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    return text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out", type=Path, default=OUT, help="where to write (docs/api.md)"
    )
    parser.add_argument(
        "--check", action="store_true", help="exit 1 if docs/api.md is stale"
    )
    args = parser.parse_args(argv)
    if args.check:
        fresh = render(descriptor_set())
        if not OUT.exists() or OUT.read_text() != fresh:
            print(f"{OUT.relative_to(REPO)} is stale: run python scripts/proto_docs.py")
            return 1
        return 0
    generate(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
