"""Every function of the top-level API carries a runnable example in its docstring, and each example
runs as written (doctest, in a fresh folder) and prints what it says."""
import doctest

import pytest

import tdpa_jax

# examples that compile a sweep or a tuning (tens of seconds on a CPU) run in the full tier only
SLOW = {"run_sweep", "run_check", "run_tune"}
FUNCTIONS = [name for name in tdpa_jax._API if name != "StudyError"]


def test_every_api_function_documents_an_example():
    missing = [name for name in FUNCTIONS if ">>> " not in (getattr(tdpa_jax, name).__doc__ or "")]
    assert not missing, f"no docstring example: {missing}"


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW else n for n in FUNCTIONS])
def test_the_docstring_example_runs_as_written(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the examples write into runs/ and baseline.json here
    function = getattr(tdpa_jax, name)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    for test in doctest.DocTestFinder().find(function, name, globs={}):
        runner.run(test)
    results = runner.summarize(verbose=False)
    assert results.attempted > 0 and results.failed == 0, f"{name}: {results}"
