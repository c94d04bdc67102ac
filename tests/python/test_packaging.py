"""Packaging of the client: the stubs setup.py generates for the wheel are the build tree's,
and importing ar3l without stubs says how to get them."""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import BUILD, REPO

CLIENT_DIR = REPO / "clients" / "python"


def load_setup_module():
    spec = importlib.util.spec_from_file_location("ar3l_setup", CLIENT_DIR / "setup.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # setup() itself only runs as __main__
    return module


@pytest.mark.skipif(
    shutil.which("protoc") is None or shutil.which("grpc_python_plugin") is None,
    reason="needs protoc and grpc_python_plugin",
)
def test_setup_generates_the_build_tree_stubs(tmp_path: Path) -> None:
    setup = load_setup_module()
    written = setup.generate_stubs(tmp_path)
    generated = sorted(p.relative_to(tmp_path) for p in written)
    built = BUILD / "python"
    expected = sorted(
        p.relative_to(built)
        for p in (built / "ar3l_pb").rglob("*")
        if p.is_file() and p.suffix != ".pyc"
    )
    assert generated == expected
    for relative in generated:
        assert (tmp_path / relative).read_bytes() == (built / relative).read_bytes(), relative
    # The generated package imports on its own (no build tree on the path).
    code = (
        "import sys; sys.path.insert(0, sys.argv[1]); "
        "from ar3l_pb.v1 import reward_service_pb2_grpc, labeler_service_pb2_grpc; "
        "print(reward_service_pb2_grpc.RewardServiceStub.__name__)"
    )
    result = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, check=True
    )
    assert result.stdout.strip() == "RewardServiceStub"


def test_import_without_stubs_is_helpful() -> None:
    code = (
        "import sys\n"
        "class Hide:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'ar3l_pb' or name.startswith('ar3l_pb.'):\n"
        "            raise ModuleNotFoundError(f'No module named {name!r}', name=name)\n"
        "sys.meta_path.insert(0, Hide())\n"
        f"sys.path.insert(0, {str(CLIENT_DIR)!r})\n"
        "import ar3l\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode != 0
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith("ModuleNotFoundError: ar3l:")
    assert "make build" in last and "build/python" in last and "pip install clients/python" in last
