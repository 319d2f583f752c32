"""The development tools stay usable: every row of the mutation sample (dev/mutations.py) still names a
line that exists, once, in its file (a refactor had left rows that mutated nothing), and tests that exist (a
row whose test was missing counted as caught)."""
import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_mutation_row_names_a_line_that_exists_once():
    spec = importlib.util.spec_from_file_location("mutations", ROOT / "dev" / "mutations.py")
    mutations = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mutations)
    assert len(mutations.MUTATIONS) > 50
    assert mutations.stale_rows() == []
    # and the check can fail: a row whose old text is gone is reported
    gone = [("gone", "tdpa_jax/core/passivity.py", "no such line in the file", "", [])]
    assert mutations.stale_rows(gone) == [("gone", 0)]
    assert mutations.missing_tests() == []  # and every row's tests exist, which an absent one would hide
    absent = [("absent", "tdpa_jax/core/passivity.py", "", "", ["tests/test_passivity.py::test_no_such_test[x]",
                                                                 "tests/no_such_file.py"])]
    assert mutations.missing_tests(absent) == [("absent", t) for t in absent[0][4]]
