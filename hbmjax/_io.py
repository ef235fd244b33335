"""Result files: written whole or not at all (temporary file + rename), read without pickle.

CSV files start with a header row; JSON files carry `schema_version` and the versions of
hbmjax, jax and numpy that wrote them.
"""

from __future__ import annotations

import csv
import io
import json
import os
import secrets
from pathlib import Path

import numpy as np

SCHEMA_VERSION = 1
def temporary_beside(path: Path):
    """(fd, name) of a new temporary file next to `path`, for a write that ends in a rename. It is
    created with mode 0o666, which the kernel reduces by the umask as for any file the user
    writes (mkstemp's 0o600 made every result readable by its owner alone); the name is random
    and the creation exclusive, as mkstemp's."""
    for _ in range(100):
        tmp = path.parent / f".{path.name}.{secrets.token_hex(8)}.tmp"
        try:
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666), str(tmp)
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name beside {path}")


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = temporary_beside(path)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_csv(path, columns: dict) -> None:
    """Write equal-length 1-D columns {name: array} as CSV with a header row (atomic).
    Floats use repr precision (17 significant digits) so a reload is bit-identical."""
    names = list(columns)
    cols = [np.asarray(columns[n]) for n in names]
    lengths = {c.shape[0] for c in cols}
    if len(lengths) > 1:
        raise ValueError(f"columns of {path} have different lengths {sorted(lengths)}")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(names)
    for row in zip(*cols):
        w.writerow([_fmt(v) for v in row])
    _atomic_write_bytes(Path(path), buf.getvalue().encode())


def _fmt(v):
    if isinstance(v, (bool, np.bool_)):
        return "1" if v else "0"
    if isinstance(v, (np.integer, int)):
        return str(int(v))
    if isinstance(v, (np.floating, float)):
        return repr(float(v))
    return str(v)


def read_csv(path) -> dict:
    """Read a CSV written by `write_csv`: {name: column}; numeric columns as float64 arrays.
    A malformed file raises `ValueError` naming the file and line."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ValueError(f"{path}: is a directory, not a CSV file") from None
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: not a text CSV file") from err
    rows = list(csv.reader(io.StringIO(text)))
    if not rows:
        raise ValueError(f"{path}: empty file (expected a header row)")
    names = rows[0]
    cols = {n: [] for n in names}
    for ln, row in enumerate(rows[1:], start=2):
        if len(row) != len(names):
            raise ValueError(f"{path}: line {ln} has {len(row)} fields, the header has {len(names)}")
        for n, v in zip(names, row):
            cols[n].append(v)
    out = {}
    for n, v in cols.items():
        try:
            out[n] = np.asarray([float(x) for x in v], dtype=np.float64)
        except ValueError:
            out[n] = np.asarray(v, dtype=object)
    return out


def write_json(path, obj: dict) -> None:
    """Write a JSON object with schema_version and library versions (atomic)."""
    import jax

    from . import __version__

    payload = dict(schema_version=SCHEMA_VERSION, versions=dict(hbmjax=__version__, jax=jax.__version__, numpy=np.__version__))
    payload.update(obj)
    _atomic_write_bytes(Path(path), (json.dumps(payload, indent=2, sort_keys=True, default=_json_default) + "\n").encode())


def read_json(path) -> dict:
    path = Path(path)
    try:
        obj = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: not a valid JSON result file ({err})") from err
    if not isinstance(obj, dict) or obj.get("schema_version") != SCHEMA_VERSION:
        raise ValueError(f"{path}: missing or unsupported schema_version (expected {SCHEMA_VERSION})")
    return obj


def _json_default(o):
    if isinstance(o, np.ndarray) or hasattr(o, "tolist"):
        return np.asarray(o).tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_text(path, text: str) -> None:
    """Write a text file (Markdown report) atomically."""
    _atomic_write_bytes(Path(path), text.encode())


def save_figure(fig, path) -> None:
    """Save a matplotlib figure as PNG atomically."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, metadata={"Software": None})
    _atomic_write_bytes(Path(path), buf.getvalue())
    import matplotlib.pyplot as plt

    plt.close(fig)
