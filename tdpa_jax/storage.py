"""Files: atomic writes, TOML reading with clear errors, and provenance (versions, git commit)."""
from __future__ import annotations

import os
import subprocess
import tempfile
import tomllib
from pathlib import Path


def atomic_write(path: Path, data: bytes | None = None, writer=None):
    """Write ``data`` (or call ``writer(tmp_path)``) to a temp file beside ``path``, then rename:
    readers see the old file or the whole new one, never a torn one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        if writer is None:
            Path(tmp).write_bytes(data)
        else:
            writer(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def read_toml(path: Path, what: str, error) -> dict:
    """Parse a TOML file; a missing or malformed file raises ``error`` naming it."""
    try:
        return tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise error(f"{what} not found: {path}") from None
    except tomllib.TOMLDecodeError as err:
        raise error(f"{path}: not valid TOML: {err}") from None


def package_versions(packages=("tdpa_jax", "jax", "jaxlib", "numpy", "pyarrow")) -> dict:
    import importlib.metadata as md

    out = {}
    for pkg in packages:
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = None
    return out


def git_commit() -> str | None:
    """The commit of the checkout the package runs from, if it is one."""
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10,
                              cwd=Path(__file__).parent).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None
