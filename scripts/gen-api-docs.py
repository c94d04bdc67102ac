#!/usr/bin/python3
"""Generates docs/api.md from the ar3l.v1 protos: every service with its RPCs, every message
with a field table, every enum with its values, each with its doc comment from the .proto files.

Input is the descriptor set that CMake builds with --include_source_info (target
`ar3l_proto_descriptor_set`, file build/proto/ar3l_v1.desc). The hand-written part of the page
(introduction, calling conventions, examples) is the header template docs/templates/api-header.md;
a line `<!-- include: PATH -->` in it is replaced by the file at PATH (relative to the repository)
in a fenced code block, so the examples in the page are the files that the docs tests run.

    scripts/gen-api-docs.py            # writes docs/api.md
    scripts/gen-api-docs.py --check    # exits 1 with a diff when docs/api.md is out of date
"""
import argparse
import difflib
import os
import re
import sys

from google.protobuf import descriptor_pb2

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGE = "ar3l.v1"
REGENERATE = ("ninja -C build ar3l_proto_descriptor_set && /usr/bin/python3 "
              "scripts/gen-api-docs.py   (or: ninja -C build docs_api)")

FDP = descriptor_pb2.FieldDescriptorProto
SCALARS = {
    FDP.TYPE_DOUBLE: "double", FDP.TYPE_FLOAT: "float", FDP.TYPE_INT64: "int64",
    FDP.TYPE_UINT64: "uint64", FDP.TYPE_INT32: "int32", FDP.TYPE_FIXED64: "fixed64",
    FDP.TYPE_FIXED32: "fixed32", FDP.TYPE_BOOL: "bool", FDP.TYPE_STRING: "string",
    FDP.TYPE_BYTES: "bytes", FDP.TYPE_UINT32: "uint32", FDP.TYPE_SFIXED32: "sfixed32",
    FDP.TYPE_SFIXED64: "sfixed64", FDP.TYPE_SINT32: "sint32", FDP.TYPE_SINT64: "sint64",
}
# Field numbers of descriptor.proto, for SourceCodeInfo paths.
FILE_MESSAGE, FILE_ENUM, FILE_SERVICE, FILE_SYNTAX = 4, 5, 6, 12
MESSAGE_FIELD, MESSAGE_NESTED, MESSAGE_ENUM, MESSAGE_ONEOF = 2, 3, 4, 8
ENUM_VALUE, SERVICE_METHOD = 2, 2


class Comments:
    """Leading comments of one file, by SourceCodeInfo path."""

    def __init__(self, file_proto):
        self.by_path = {}
        for location in file_proto.source_code_info.location:
            if location.HasField("leading_comments"):
                self.by_path[tuple(location.path)] = location.leading_comments

    def get(self, path):
        text = self.by_path.get(tuple(path), "")
        lines = [line[1:] if line.startswith(" ") else line for line in text.split("\n")]
        while lines and not lines[-1].strip():
            lines.pop()
        while lines and not lines[0].strip():
            lines.pop(0)
        return "\n".join(line.rstrip() for line in lines)


def block(text):
    """A comment as Markdown paragraphs. Indented lines (diagrams) become a code block."""
    out, code = [], []
    for line in text.split("\n"):
        if line.startswith(("Errors:", "Errors, ", "Per item:")) and out and out[-1]:
            out.append("")  # the error list of an RPC is a paragraph of its own
        if line.startswith("  ") and not line.lstrip().startswith(("*", "-")) and (
                code or not out or not out[-1].startswith(("*", "  "))):
            code.append(line)
            continue
        if code:
            out += ["", "```"] + [c[2:] for c in code] + ["```", ""]
            code = []
        out.append(line)
    if code:
        out += ["", "```"] + [c[2:] for c in code] + ["```"]
    return "\n".join(out).strip("\n")


def cell(text):
    """A comment inside a table cell: one line, bullets kept as line breaks."""
    if not text:
        return ""
    parts = []
    for line in text.split("\n"):
        stripped = line.strip()
        if not stripped:
            continue
        if stripped.startswith("* "):
            parts.append("<br>• " + stripped[2:])
        elif parts:
            parts.append(" " + stripped)
        else:
            parts.append(stripped)
    return "".join(parts).replace("|", "\\|")


def anchor(full_name):
    return full_name.lstrip(".")


def short(full_name):
    name = full_name.lstrip(".")
    return name[len(PACKAGE) + 1:] if name.startswith(PACKAGE + ".") else name


class Generator:
    def __init__(self, descriptor_set):
        files = [f for f in descriptor_set.file if f.package == PACKAGE]
        # Services first (in build order), then the shared messages.
        self.files = [f for f in files if f.service] + [f for f in files if not f.service]
        if not self.files:
            raise SystemExit(f"gen-api-docs: no {PACKAGE} files in the descriptor set")
        if not any(f.source_code_info.location for f in self.files):
            raise SystemExit("gen-api-docs: the descriptor set has no source info "
                             "(build it with --include_source_info)")
        self.maps = {}  # full name of a map entry message -> (key field, value field)
        for f in self.files:
            for message, full in self._all_messages(f.message_type, "." + PACKAGE):
                if message.options.map_entry:
                    self.maps[full] = (message.field[0], message.field[1])

    def _all_messages(self, messages, prefix):
        for message in messages:
            full = f"{prefix}.{message.name}"
            yield message, full
            yield from self._all_messages(message.nested_type, full)

    def type_of(self, field):
        if field.type in (FDP.TYPE_MESSAGE, FDP.TYPE_ENUM):
            if field.type_name in self.maps:
                key, value = self.maps[field.type_name]
                return f"map<{self.type_of(key)}, {self.type_of(value)}>"
            if field.type_name.startswith("." + PACKAGE + "."):
                return f"[{short(field.type_name)}](#{anchor(field.type_name)})"
            return f"`{field.type_name.lstrip('.')}`"
        return SCALARS[field.type]

    def label_of(self, field, message):
        if field.type_name in self.maps:
            return "map"
        if field.label == FDP.LABEL_REPEATED:
            return "repeated"
        if field.proto3_optional:
            return "optional"
        if field.HasField("oneof_index"):
            return f"oneof `{message.oneof_decl[field.oneof_index].name}`"
        return ""

    def render(self, header):
        out = [header.rstrip("\n"), ""]
        out += ["<!-- Everything below is generated from proto/ar3l/v1/*.proto by "
                "scripts/gen-api-docs.py; edit the .proto comments, not this page. -->", ""]
        out += ["## Reference", "", "Generated from the comments of `proto/ar3l/v1/*.proto`.", ""]
        out += self.contents()
        for f in self.files:
            out += self.render_file(f)
        return "\n".join(out).rstrip("\n") + "\n"

    def contents(self):
        out = []
        for f in self.files:
            out.append(f"* [`{f.name}`](#{self.file_anchor(f)})")
            for service in f.service:
                full = f"{PACKAGE}.{service.name}"
                rpcs = ", ".join(f"[{m.name}](#{full}.{m.name})" for m in service.method)
                out.append(f"  * service [{service.name}](#{full}): {rpcs}")
            names = [(m, f"{PACKAGE}.{m.name}") for m in f.message_type]
            if names:
                out.append("  * messages: " + ", ".join(f"[{m.name}](#{full})" for m, full in names))
            if f.enum_type:
                out.append("  * enums: " + ", ".join(
                    f"[{e.name}](#{PACKAGE}.{e.name})" for e in f.enum_type))
        return out + [""]

    @staticmethod
    def file_anchor(f):
        return "file-" + re.sub(r"[^a-z0-9]+", "-", f.name.lower()).strip("-")

    def render_file(self, f):
        comments = Comments(f)
        out = [f'<a id="{self.file_anchor(f)}"></a>', "", f"### `{f.name}`", ""]
        intro = comments.get([FILE_SYNTAX])
        if intro:
            out += [block(intro), ""]
        for i, service in enumerate(f.service):
            out += self.render_service(service, comments, [FILE_SERVICE, i])
        for i, message in enumerate(f.message_type):
            out += self.render_message(message, f"{PACKAGE}.{message.name}", comments,
                                       [FILE_MESSAGE, i])
        for i, enum in enumerate(f.enum_type):
            out += self.render_enum(enum, f"{PACKAGE}.{enum.name}", comments, [FILE_ENUM, i])
        return out

    def render_service(self, service, comments, path):
        full = f"{PACKAGE}.{service.name}"
        out = [f'<a id="{full}"></a>', "", f"#### service `{service.name}`", ""]
        text = comments.get(path)
        if text:
            out += [block(text), ""]
        for i, method in enumerate(service.method):
            request = ("stream " if method.client_streaming else "") + \
                f"[{short(method.input_type)}](#{anchor(method.input_type)})"
            response = ("stream " if method.server_streaming else "") + \
                f"[{short(method.output_type)}](#{anchor(method.output_type)})"
            out += [f'<a id="{full}.{method.name}"></a>', "",
                    f"##### `{service.name}.{method.name}`", "",
                    f"`rpc {method.name}` ({request}) returns ({response})", ""]
            text = comments.get(path + [SERVICE_METHOD, i])
            if text:
                out += [block(text), ""]
        return out

    def render_message(self, message, full, comments, path):
        if message.options.map_entry:
            return []
        name = short("." + full)
        out = [f'<a id="{full}"></a>', "", f"#### message `{name}`", ""]
        text = comments.get(path)
        if text:
            out += [block(text), ""]
        if message.field:
            out += ["| Field | Type | Label | No. | Description |", "|---|---|---|---|---|"]
            for i, field in enumerate(message.field):
                out.append(f"| `{field.name}` | {self.type_of(field)} | "
                           f"{self.label_of(field, message)} | {field.number} | "
                           f"{cell(comments.get(path + [MESSAGE_FIELD, i]))} |")
            out.append("")
        else:
            out += ["No fields.", ""]
        oneofs = [(i, o) for i, o in enumerate(message.oneof_decl)
                  if not any(f.proto3_optional and f.oneof_index == i for f in message.field)]
        for i, oneof in oneofs:
            text = comments.get(path + [MESSAGE_ONEOF, i])
            members = ", ".join(f"`{f.name}`" for f in message.field
                                if f.HasField("oneof_index") and f.oneof_index == i)
            out += [f"oneof `{oneof.name}` ({members})" + (f": {cell(text)}" if text else ""), ""]
        for i, enum in enumerate(message.enum_type):
            out += self.render_enum(enum, f"{full}.{enum.name}", comments,
                                    path + [MESSAGE_ENUM, i])
        for i, nested in enumerate(message.nested_type):
            out += self.render_message(nested, f"{full}.{nested.name}", comments,
                                       path + [MESSAGE_NESTED, i])
        return out

    def render_enum(self, enum, full, comments, path):
        name = short("." + full)
        out = [f'<a id="{full}"></a>', "", f"#### enum `{name}`", ""]
        text = comments.get(path)
        if text:
            out += [block(text), ""]
        out += ["| Value | Number | Description |", "|---|---|---|"]
        for i, value in enumerate(enum.value):
            out.append(f"| `{value.name}` | {value.number} | "
                       f"{cell(comments.get(path + [ENUM_VALUE, i]))} |")
        return out + [""]


def expand_includes(header):
    def include(match):
        path = match.group(1).strip()
        with open(os.path.join(REPO, path), encoding="utf-8") as f:
            body = f.read().rstrip("\n")
        language = {".py": "python", ".cc": "cpp", ".sh": "sh", ".yaml": "yaml"}.get(
            os.path.splitext(path)[1], "")
        return f"```{language}\n{body}\n```\n\n(`{path}`)"
    return re.sub(r"^<!-- include: (.+?) -->$", include, header, flags=re.MULTILINE)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--descriptor-set", default=os.path.join(REPO, "build/proto/ar3l_v1.desc"))
    parser.add_argument("--header", default=os.path.join(REPO, "docs/templates/api-header.md"))
    parser.add_argument("--out", default=os.path.join(REPO, "docs/api.md"))
    parser.add_argument("--check", action="store_true",
                        help="compare with --out instead of writing it; exit 1 if it differs")
    args = parser.parse_args()

    if not os.path.exists(args.descriptor_set):
        raise SystemExit(f"gen-api-docs: {args.descriptor_set} is missing; build it with "
                         "`ninja -C build ar3l_proto_descriptor_set`")
    descriptor_set = descriptor_pb2.FileDescriptorSet()
    with open(args.descriptor_set, "rb") as f:
        descriptor_set.ParseFromString(f.read())
    with open(args.header, encoding="utf-8") as f:
        header = expand_includes(f.read())
    page = Generator(descriptor_set).render(header)

    if not args.check:
        with open(args.out, "w", encoding="utf-8") as f:
            f.write(page)
        print(f"gen-api-docs: wrote {os.path.relpath(args.out, REPO)}")
        return 0
    current = open(args.out, encoding="utf-8").read() if os.path.exists(args.out) else ""
    if current == page:
        print(f"gen-api-docs: {os.path.relpath(args.out, REPO)} is up to date")
        return 0
    diff = list(difflib.unified_diff(current.splitlines(), page.splitlines(),
                                     "docs/api.md (committed)", "docs/api.md (generated)",
                                     lineterm="", n=1))
    print("\n".join(diff[:60]) + ("\n..." if len(diff) > 60 else ""))
    print(f"\ngen-api-docs: docs/api.md is out of date with proto/ar3l/v1/*.proto, "
          f"docs/templates/api-header.md or docs/examples/.\nRegenerate it with:\n  {REGENERATE}\n"
          "and commit the result.", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
