"""The user compile-cache folder stays under its size limit, least recently used programs first
(`_cache.prune`; JAX's own limit is off because it scans the folder on every write)."""

import os

from hbmjax._cache import prune


def _program(d, key, size, t_modified, t_accessed=None):
    p = d / f"{key}-cache"
    p.write_bytes(b"x" * size)
    (d / f"{key}-atime").write_bytes(b"\0" * 8)
    os.utime(p, (t_accessed if t_accessed is not None else t_modified, t_modified))
    return p


def test_prune_keeps_the_folder_under_its_limit_least_recently_used_first(tmp_path):
    d = tmp_path
    for i in range(6):  # written at times 1..6
        _program(d, f"p{i}", 1000, 1e9 + i)
    _program(d, "old_but_read", 1000, 1e9 - 100, t_accessed=1e9 + 100)  # written first, read last
    (d / "orphan-atime").write_bytes(b"\0" * 8)  # its program was evicted by another process
    assert prune(str(d), max_bytes=3500) == 4  # 7000 bytes -> 3000: the four least recently used go
    left = sorted(f.name for f in d.iterdir() if f.name.endswith("-cache"))
    assert left == ["old_but_read-cache", "p4-cache", "p5-cache"]
    assert sorted(f.name for f in d.iterdir() if f.name.endswith("-atime")) == ["old_but_read-atime", "p4-atime", "p5-atime"]
    # at most once an hour per folder: a second process does not scan it again
    _program(d, "p9", 5000, 1e9 + 9)
    assert prune(str(d), max_bytes=3500) == 0 and (d / "p9-cache").exists()
    assert prune(str(d), max_bytes=3500, every_s=0) == 3  # 8000 bytes; by last use: p4, p5, p9, old_but_read
    assert sorted(f.name for f in d.iterdir() if f.name.endswith("-cache")) == ["old_but_read-cache"]


def test_prune_of_a_missing_or_small_folder_deletes_nothing(tmp_path):
    assert prune(str(tmp_path / "absent")) == 0
    _program(tmp_path, "a", 10, 1e9)
    assert prune(str(tmp_path), max_bytes=10) == 0 and (tmp_path / "a-cache").exists()
