"""Meta-tests: the public surface is documented, the packages say what they own."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import pytest

PACKAGES = ["choreography", "onboard", "link", "gcs"]


def _modules():
    for pkg in PACKAGES:
        mod = importlib.import_module(pkg)
        yield mod
        for info in pkgutil.walk_packages(mod.__path__, prefix=f"{pkg}."):
            yield importlib.import_module(info.name)


@pytest.mark.parametrize("pkg", PACKAGES)
def test_package_docstring_says_what_it_owns(pkg):
    doc = importlib.import_module(pkg).__doc__ or ""
    assert len(doc.strip()) > 60


def test_public_functions_document_their_arguments():
    missing = []
    for mod in _modules():
        for name, obj in vars(mod).items():
            if name.startswith("_") or not inspect.isfunction(obj) or obj.__module__ != mod.__name__:
                continue
            doc = inspect.getdoc(obj) or ""
            if not doc:
                missing.append(f"{mod.__name__}.{name}: no docstring")
                continue
            params = [p for p in inspect.signature(obj).parameters if p not in ("self", "cls")]
            if len(params) > 1 or (params and "Args:" in doc):
                for p in params:
                    if p not in doc:
                        missing.append(f"{mod.__name__}.{name}: argument {p!r} undocumented")
    assert not missing, "\n".join(missing)


def test_showfile_imports_no_compiler_dependencies():
    import subprocess
    import sys

    code = ("import sys; import choreography.showfile; "
            "bad = [m for m in ('ruckig', 'toppra', 'matplotlib', 'choreography.compile') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
