"""Writes docs/api.md from the docstrings of everything in `hbmjax.__all__`.

    python docs/_make_api.py          (tests/test_docs.py checks that docs/api.md is current)
"""

import inspect
import sys
from pathlib import Path


def render() -> str:
    import hbmjax as hj

    out = ["# API reference", "", "Generated from the docstrings by `python docs/_make_api.py`; do not edit by hand.", ""]
    for name in sorted(hj.__all__, key=str.lower):
        obj = getattr(hj, name)
        if inspect.ismodule(obj):
            out += [f"## `hbmjax.{name}` (module)", "", inspect.getdoc(obj) or "", ""]
            for fn_name, fn in sorted(inspect.getmembers(obj, inspect.isfunction)):
                if fn_name.startswith("_") or fn.__module__ != obj.__name__:
                    continue
                out += [f"### `{name}.{fn_name}{_sig(fn)}`", "", inspect.getdoc(fn) or "", ""]
            continue
        kind = "class" if inspect.isclass(obj) else "function"
        out += [f"## `hbmjax.{name}{_sig(obj)}` ({kind})", "", inspect.getdoc(obj) or "", ""]
        if inspect.isclass(obj):
            for m_name, m in sorted(vars(obj).items()):
                if m_name.startswith("_") or not (inspect.isfunction(m) or isinstance(m, property)):
                    continue
                doc = inspect.getdoc(m)
                if doc:
                    out += [f"- `{m_name}`: {doc.splitlines()[0]}"]
            out += [""]
    return "\n".join(out).rstrip() + "\n"


def _sig(obj) -> str:
    try:
        s = str(inspect.signature(obj))
    except (TypeError, ValueError):
        return ""
    return s if len(s) < 160 else "(...)"


if __name__ == "__main__":
    path = Path(__file__).with_name("api.md")
    path.write_text(render())
    print(f"wrote {path}", file=sys.stderr)
