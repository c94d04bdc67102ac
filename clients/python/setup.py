"""Packaging of the AR3L Python client (metadata in pyproject.toml).

The package imports the generated stubs of ``proto/ar3l/v1`` as the top-level package
``ar3l_pb`` (``from ar3l_pb.v1 import reward_service_pb2``). They are not in this source tree:
``build_py`` generates them into the wheel with ``protoc --python_out`` and
``protoc --grpc_python_out --plugin=protoc-gen-grpc_python=$(which grpc_python_plugin)``, and
rewrites the module paths ``ar3l.v1`` -> ``ar3l_pb.v1`` exactly like the CMake build
(``proto/cmake/python_package.cmake``), so that the stubs do not clash with this package. The
standard ``grpc.health.v1`` (``proto/grpc/health/v1/health.proto``, used by
``RewardClient.health_check``) goes the same way into ``ar3l_pb.grpc_health.v1``, with a
descriptor pool of its own (so that grpcio-health-checking's copy may be imported too).

Where things come from:

* the .proto files (``ar3l/v1/*.proto``, ``grpc/health/v1/health.proto``):
  ``$AR3L_PROTO_DIR``, else ``proto/`` beside this file (in an sdist), else ``../../proto``
  (the repository);
* protoc: ``$PROTOC``, else ``protoc`` on PATH (Debian: protobuf-compiler);
* the gRPC plugin: ``$GRPC_PYTHON_PLUGIN``, else ``grpc_python_plugin`` on PATH (Debian:
  protobuf-compiler-grpc). Without protoc or the plugin, ``python -m grpc_tools.protoc`` is used
  when grpcio-tools is importable (e.g. ``pip install --no-build-isolation``).
"""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import List, Optional

from setuptools import setup
from setuptools.command.build_py import build_py
from setuptools.command.sdist import sdist

HERE = Path(__file__).resolve().parent
PROTO_FILES = [
    "ar3l/v1/common.proto",
    "ar3l/v1/reward_service.proto",
    "ar3l/v1/labeler_service.proto",
]
SERVICE_FILES = ["ar3l/v1/reward_service.proto", "ar3l/v1/labeler_service.proto"]
HEALTH_FILE = "grpc/health/v1/health.proto"
# (proto package, subpackage of ar3l_pb, own descriptor pool), as proto/cmake/python_package.cmake
PACKAGES = [("ar3l.v1", "v1", False), ("grpc.health.v1", "grpc_health.v1", True)]


def proto_root() -> Path:
    """The directory that holds ``ar3l/v1/*.proto`` and ``grpc/health/v1/health.proto``."""
    candidates = []
    if os.environ.get("AR3L_PROTO_DIR"):
        candidates.append(Path(os.environ["AR3L_PROTO_DIR"]))
    candidates += [HERE / "proto", HERE.parent.parent / "proto"]
    for candidate in candidates:
        if all((candidate / f).is_file() for f in PROTO_FILES + [HEALTH_FILE]):
            return candidate.resolve()
    raise SystemExit(
        "ar3l: cannot find proto/ar3l/v1/*.proto (looked in "
        + ", ".join(str(c) for c in candidates)
        + "); set AR3L_PROTO_DIR to the repository's proto/ directory"
    )


def _run(command: List[str]) -> None:
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        raise SystemExit(
            f"ar3l: {' '.join(command)} failed ({result.returncode}):\n{result.stderr}"
        )


def _protoc_commands(root: Path, out: Path) -> List[List[str]]:
    protoc = os.environ.get("PROTOC") or shutil.which("protoc")
    plugin = os.environ.get("GRPC_PYTHON_PLUGIN") or shutil.which("grpc_python_plugin")
    if protoc and plugin:
        return [
            [
                protoc,
                f"--proto_path={root}",
                f"--python_out={out}",
                f"--pyi_out={out}",
                *PROTO_FILES,
                HEALTH_FILE,
            ],
            [
                protoc,
                f"--proto_path={root}",
                f"--grpc_python_out={out}",
                f"--plugin=protoc-gen-grpc_python={plugin}",
                *SERVICE_FILES,
                HEALTH_FILE,
            ],
        ]
    if importlib.util.find_spec("grpc_tools") is None:
        raise SystemExit(
            "ar3l: generating the gRPC stubs needs protoc and grpc_python_plugin on PATH "
            "(Debian/Ubuntu: apt-get install protobuf-compiler protobuf-compiler-grpc; or set "
            "PROTOC and GRPC_PYTHON_PLUGIN), or grpcio-tools installed (then build with "
            "pip install --no-build-isolation)"
        )
    base = [sys.executable, "-m", "grpc_tools.protoc", f"--proto_path={root}"]
    return [
        base + [f"--python_out={out}", f"--pyi_out={out}", *PROTO_FILES, HEALTH_FILE],
        base + [f"--grpc_python_out={out}", *SERVICE_FILES, HEALTH_FILE],
    ]


def generate_stubs(target: Path) -> List[Path]:
    """Generates the package ``ar3l_pb`` (``ar3l_pb/v1/*_pb2*.py``, ``*.pyi``, and
    ``ar3l_pb/grpc_health/v1/health_pb2*``) under `target`.

    Returns:
        The files written.
    """
    root = proto_root()
    package = target / "ar3l_pb"
    written: List[Path] = []
    with tempfile.TemporaryDirectory(prefix="ar3l-protoc-") as raw:
        raw_dir = Path(raw)
        for command in _protoc_commands(root, raw_dir):
            _run(command)
        for proto_package, subpackage, own_pool in PACKAGES:
            sub_dir = package.joinpath(*subpackage.split("."))
            sub_dir.mkdir(parents=True, exist_ok=True)
            escaped = re.escape(proto_package)
            for source in sorted(raw_dir.joinpath(*proto_package.split(".")).iterdir()):
                if source.suffix not in (".py", ".pyi"):
                    continue
                text = source.read_text(encoding="utf-8")
                text = re.sub(
                    rf"(^|\n)from {escaped} import ", rf"\1from ar3l_pb.{subpackage} import ", text
                )
                text = re.sub(
                    rf"'{escaped}\.([A-Za-z0-9_]+_pb2)'", rf"'ar3l_pb.{subpackage}.\1'", text
                )
                if own_pool:
                    text = text.replace(
                        "DESCRIPTOR = _descriptor_pool.Default().",
                        "_pool = _descriptor_pool.DescriptorPool()\nDESCRIPTOR = _pool.",
                    )
                destination = sub_dir / source.name
                destination.write_text(text, encoding="utf-8")
                written.append(destination)
    inits = {
        package / "__init__.py": '"""Generated gRPC stubs of the AR3L wire contract '
        '(proto/ar3l/v1). Do not edit."""\n',
        package / "v1" / "__init__.py": '"""ar3l.v1 messages (*_pb2) and gRPC stubs '
        '(*_pb2_grpc), generated by protoc."""\n',
        package / "py.typed": "",
        package / "grpc_health" / "__init__.py": '"""grpc.health.v1 '
        '(proto/grpc/health/v1/health.proto), generated. Do not edit."""\n',
        package / "grpc_health" / "v1" / "__init__.py": '"""grpc.health.v1 messages '
        '(health_pb2) and stubs (health_pb2_grpc), generated by protoc."""\n',
    }
    for path, text in inits.items():
        path.write_text(text, encoding="utf-8")
        written.append(path)
    return written


class BuildPyWithStubs(build_py):
    """build_py that also generates the ``ar3l_pb`` stubs into the build directory."""

    def run(self) -> None:
        super().run()
        self._stub_outputs: List[Path] = []
        if not self.dry_run:
            self._stub_outputs = generate_stubs(Path(self.build_lib))
            if self.compile:
                self.byte_compile([str(p) for p in self._stub_outputs if p.suffix == ".py"])

    def get_outputs(self, include_bytecode: bool = True) -> List[str]:
        outputs = list(super().get_outputs(include_bytecode))
        return outputs + [str(p) for p in getattr(self, "_stub_outputs", [])]


class SdistWithProtos(sdist):
    """sdist that ships the .proto files (as ``proto/``), so the sdist builds on its own."""

    def make_release_tree(self, base_dir: str, files: List[str]) -> None:
        super().make_release_tree(base_dir, files)
        root: Optional[Path] = proto_root()
        for name in PROTO_FILES + [HEALTH_FILE]:
            destination = Path(base_dir) / "proto" / name
            destination.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(root / name, destination)


if __name__ == "__main__":  # setuptools runs this file as __main__; tests import it
    setup(cmdclass={"build_py": BuildPyWithStubs, "sdist": SdistWithProtos})
