"""Files: atomic writes, TOML reading with clear errors, and provenance (versions, git commit)."""
from __future__ import annotations

import contextlib
import os
import subprocess
import tempfile
import tomllib
from pathlib import Path


TMP_SUFFIX = ".tmp"


def current_umask() -> int:
    """The process's umask (read by setting and restoring it)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write(path: Path, data: bytes | None = None, writer=None):
    """Write ``data`` (or call ``writer(tmp_path)``) to a temp file beside ``path``, then rename:
    readers see the old file or the whole new one, never a torn one. The file gets the permissions
    a plain ``open`` would give it (0666 less the umask; mkstemp's own are 0600, unreadable to a
    group on a shared cluster)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TMP_SUFFIX, dir=path.parent)
    os.close(fd)
    try:
        if writer is None:
            Path(tmp).write_bytes(data)
        else:
            writer(tmp)
        os.chmod(tmp, 0o666 & ~current_umask())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def remove_stale_temp_files(directory: Path) -> int:
    """Remove the temp files that a killed ``atomic_write`` left in ``directory`` (not recursive);
    call it only while holding the directory's lock. Returns how many were removed."""
    removed = 0
    for tmp in Path(directory).glob(f".*{TMP_SUFFIX}"):
        if tmp.is_file():
            tmp.unlink()
            removed += 1
    return removed


def _json_safe(obj, path, nonfinite):
    """obj with non-finite floats as None; their paths appended to ``nonfinite``."""
    import math

    if isinstance(obj, float) and not math.isfinite(obj):
        nonfinite.append(path)
        return None
    if isinstance(obj, dict):
        return {k: _json_safe(v, f"{path}.{k}" if path else str(k), nonfinite) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v, f"{path}[{i}]", nonfinite) for i, v in enumerate(obj)]
    if hasattr(obj, "item") and getattr(obj, "ndim", 1) == 0:  # numpy scalars
        return _json_safe(obj.item(), path, nonfinite)
    return obj


def strict_json(obj: dict, indent=2) -> bytes:
    """JSON that strict readers accept (RFC 8259: no NaN or Infinity literals): every non-finite
    number becomes null, and a top-level ``nonfinite_fields`` lists where (absent when none)."""
    import json

    nonfinite: list[str] = []
    safe = _json_safe(obj, "", nonfinite)
    if nonfinite:
        safe["nonfinite_fields"] = nonfinite
    return json.dumps(safe, indent=indent, allow_nan=False).encode()


class DirectoryLocked(RuntimeError):
    """Another process holds the output directory's lock."""


@contextlib.contextmanager
def directory_lock(directory: Path, name: str = ".lock"):
    """Hold an exclusive, non-blocking lock on ``directory/name`` (fcntl.flock) for the block; the
    holder's pid, host and start time are written into the lock file, and a second process gets
    DirectoryLocked naming them. The lock dies with its process (a kill leaves no stale lock)."""
    import fcntl
    import socket
    import time

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / name
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666 & ~current_umask())
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = Path(path).read_text().strip() or "another process"
            raise DirectoryLocked(f"{directory} is in use by {holder} (lock file {path}); wait for it to finish, "
                                  "or choose another --out") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"pid {os.getpid()} on {socket.gethostname()} since "
                     f"{time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}\n".encode())
        yield path
    finally:
        os.close(fd)  # releases the lock


def read_toml(path: Path, what: str, error) -> dict:
    """Parse a TOML file; a missing or malformed file raises ``error`` naming it."""
    try:
        return tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise error(f"{what} not found: {path}") from None
    except IsADirectoryError:
        raise error(f"{path}: is a directory, expected a {what} (a TOML file)") from None
    except UnicodeDecodeError:
        raise error(f"{path}: not a text file, expected a {what} (a TOML file)") from None
    except PermissionError:
        raise error(f"{path}: not readable (permission denied)") from None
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


def provenance(packages=("tdpa_jax", "jax", "jaxlib", "numpy", "pyarrow")) -> dict:
    """What a result was computed with: float precision, devices, git commit, package versions."""
    import jax
    import jax.numpy as jnp

    return {"precision": str(jnp.dtype(jnp.result_type(float))), "devices": [str(d) for d in jax.devices()],
            "git_commit": git_commit(), "versions": package_versions(packages)}


def git_commit() -> str | None:
    """The commit of the checkout the package runs from, if it is one."""
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10,
                              cwd=Path(__file__).parent).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None
