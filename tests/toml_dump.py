"""A small TOML writer for the fuzz tests (they build documents and write them back).

It need not be perfect: text it writes that is not valid TOML is one more bad
input the config reader must refuse cleanly.
"""

from __future__ import annotations

import json
import math
from typing import Any


def value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{key(k)} = {value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def key(k: str) -> str:
    bare = k and all(c.isascii() and (c.isalnum() or c in "-_") for c in k)
    return k if bare else json.dumps(k, ensure_ascii=False)


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def dumps(doc: dict[str, Any], prefix: str = "") -> str:
    lines: list[str] = []
    for k, v in doc.items():
        if not isinstance(v, dict) and not _is_table_array(v):
            lines.append(f"{key(k)} = {value(v)}")
    for k, v in doc.items():
        name = f"{prefix}.{key(k)}" if prefix else key(k)
        if isinstance(v, dict):
            lines.append(f"\n[{name}]")
            lines.append(dumps(v, name))
        elif _is_table_array(v):
            for t in v:
                lines.append(f"\n[[{name}]]")
                lines.append(dumps(t, name))
    return "\n".join(x for x in lines if x) + "\n"
