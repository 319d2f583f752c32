"""Wall time of each code cell of studies/gain_tuning.ipynb in the CI's small configuration (the parameter
cell of tests/test_notebook.py, the tests' XLA flags), one fresh kernel:

    python3 bench/experiments/notebook_cells.py [OUT_DIR]

Session 19 used it to find where the notebook test's time went (its 1-DoF tuning cell: 152 s before the
tuning compiled each program once, 41 s after)."""
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))
import conftest  # noqa: E402,F401  (the tests' XLA flags, before the kernel inherits the environment)
import nbclient  # noqa: E402
import nbformat  # noqa: E402
from test_notebook import SMALL  # noqa: E402

out = sys.argv[1] if len(sys.argv) > 1 else tempfile.mkdtemp(prefix="gain-tuning-")
nb = nbformat.read(ROOT / "studies" / "gain_tuning.ipynb", as_version=4)
next(c for c in nb.cells if "parameters" in c.get("metadata", {}).get("tags", [])).source = SMALL.format(out=out)
client = nbclient.NotebookClient(nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}})
with client.setup_kernel():
    for index, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            start = time.perf_counter()
            client.execute_cell(cell, index)
            print(f"cell {index:2d}: {time.perf_counter() - start:6.1f} s  {cell.source.splitlines()[0][:80]}", flush=True)
