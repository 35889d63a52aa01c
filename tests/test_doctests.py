"""Every docstring Example in torchsil runs as a doctest (they are kept cheap), one test per module."""
from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import torchsil

MODULES = sorted(m.name for m in pkgutil.walk_packages(torchsil.__path__, prefix="torchsil."))


def test_modules_found():
    assert "torchsil.runtime.atomic" in MODULES and "torchsil.cli.track" in MODULES


@pytest.mark.parametrize("name", MODULES)
def test_doctests(name):
    module = importlib.import_module(name)
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    for test in finder.find(module, name, globs=dict(vars(module))):
        if not test.examples:
            continue
        runner.run(test, out=lambda s: None)
    result = runner.summarize(verbose=False)
    if result.failed:  # rerun to show what failed
        report: list[str] = []
        runner2 = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
        for test in finder.find(module, name, globs=dict(vars(module))):
            runner2.run(test, out=report.append)
        pytest.fail("".join(report)[:4000])
