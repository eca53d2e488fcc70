"""The command's entry point: the process is set up before torch is imported."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from deeptiling.__main__ import prepare_process

ROOT = Path(__file__).resolve().parents[1]


def run(code: str) -> str:
    """stdout of `code` in a fresh interpreter, without THP_MEM_ALLOC_ENABLE in its environment."""
    environ = {k: v for k, v in os.environ.items() if k != "THP_MEM_ALLOC_ENABLE"}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                          env=environ).stdout.strip()


def test_the_command_is_the_entry_point():
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts == {"deeptiling": "deeptiling.__main__:main"}


def test_the_package_and_its_entry_point_import_without_torch():
    # were torch imported here, the allocator would have read its settings before prepare_process made them
    assert run("import sys, deeptiling, deeptiling.__main__; print('torch' in sys.modules)") == "False"


def test_the_package_s_names_are_imported_on_first_use():
    assert run("import deeptiling, sys; s = deeptiling.Session; print(s.__module__, 'torch' in sys.modules)") \
        == "deeptiling.session True"
    assert run("import deeptiling; print(deeptiling.metrics.__name__)") == "deeptiling.metrics"
    with pytest.raises(subprocess.CalledProcessError) as failed:
        run("import deeptiling; deeptiling.nothing")
    assert "module 'deeptiling' has no attribute 'nothing'" in failed.value.stderr


def test_prepare_process_asks_for_huge_pages_and_keeps_a_value_already_set():
    environ: dict[str, str] = {}
    prepare_process(environ)
    assert environ == {"THP_MEM_ALLOC_ENABLE": "1"}
    environ = {"THP_MEM_ALLOC_ENABLE": "0"}
    prepare_process(environ)
    assert environ == {"THP_MEM_ALLOC_ENABLE": "0"}


def huge_kb_of_a_64_mb_tensor(setup: str) -> int:
    """The process's anonymous huge pages (kB) after `setup`, then torch's import and a 64 MB tensor written."""
    return int(run(f"{setup}\nimport re, torch\nt = torch.ones(16 << 20)\n"
                   "print(re.search(r'AnonHugePages:\\s+(\\d+)', open('/proc/self/smaps_rollup').read())[1])"))


def thp_mode() -> str | None:
    try:
        text = Path("/sys/kernel/mm/transparent_hugepage/enabled").read_text()
    except OSError:
        return None
    return text[text.index("[") + 1: text.index("]")]


@pytest.mark.skipif(thp_mode() != "madvise", reason="huge pages only on request: Linux with THP in madvise mode")
def test_torch_s_large_buffers_get_huge_pages_after_prepare_process_alone():
    assert huge_kb_of_a_64_mb_tensor("") == 0
    assert huge_kb_of_a_64_mb_tensor("from deeptiling.__main__ import prepare_process; prepare_process()") >= 32768


def test_the_names_for_type_checkers_are_the_names_imported_on_first_use():
    import ast

    import deeptiling

    tree = ast.parse(Path(deeptiling.__file__).read_text())
    guarded = next(n for n in tree.body if isinstance(n, ast.If) and getattr(n.test, "id", "") == "TYPE_CHECKING")
    imported = {(n.module, a.name) for n in guarded.body for a in n.names}
    assert imported == {(module, name) for module, names in deeptiling._EXPORTS.items() for name in names}
