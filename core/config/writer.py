"""Writing a taught transform into a person's cell file, keeping the rest of it as they wrote it.

`write_matrix(path, "camera", "T_base_camera", m)` (hand-eye calibration) and `write_matrix(path, "robot",
"base_in_world", m)` (the taught world frame) replace that one key's value, however many lines it spans,
or add it to its table (or add the table); every other line, comment and table stays as it was. The new
text must parse to exactly the old file's data with that one value changed and must load as a cell file
(`load_config`) before it replaces the file (atomically), so a file this cannot edit safely is left as it
was, with one `UserError` line.

Thread: any (it reads and writes the file; one writer per file at a time).
"""

from __future__ import annotations

import copy
import os
import re
import shutil
import tempfile
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from core.config.cell import MAX_CONFIG_BYTES, load_config
from core.errors import ConfigError, UserError
from core.files import read_text
from core.transforms import rigid_problem

_HEADER = re.compile(r"^\s*(\[\[?)\s*([^\[\]]+?)\s*\]\]?\s*$")
"""A table header (`[robot]`, `[[vocabulary.categories]]`) once its comment is cut off."""


def write_matrix(path: str | Path, table: str, key: str, matrix: npt.ArrayLike) -> list[list[float]]:
    """Set `key` in the `[table]` table of the TOML cell file at `path` to the rigid 4x4 `matrix` (written
    with 6 decimals, one row a line), keeping everything else; returns the rows as stored. Raises
    UserError (the file untouched) when the matrix is not rigid, the file cannot be read or written, or
    the edit would change anything but that value or not load back."""
    p = Path(path)
    if problem := rigid_problem(matrix):
        raise UserError(f"{table}.{key} {problem}")
    rows = [[float(f"{v:.6f}") + 0.0 for v in row] for row in np.asarray(matrix, dtype=np.float64)]
    text = read_text(p, MAX_CONFIG_BYTES, ConfigError, "configuration file")
    try:
        before = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: not valid TOML: {e}") from None
    new_text = _replace(text, table, key, rows)
    expected = copy.deepcopy(before)
    if not isinstance(expected.setdefault(table, {}), dict):
        raise UserError(f"{p}: `{table}` is not a table; set {table}.{key} by hand")
    expected[table][key] = rows
    try:
        after: Any = tomllib.loads(new_text)
    except tomllib.TOMLDecodeError:
        after = None
    if after != expected:
        raise UserError(
            f"{p}: cannot set {table}.{key} without changing other lines (how it is written); set it by hand"
        )
    tmp = ""
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(new_text)
        shutil.copymode(p, tmp)
        try:
            stored = getattr(getattr(load_config(tmp), table), key)
        except ConfigError as e:
            raise ConfigError(str(e).replace(tmp, str(p))) from None
        if not np.allclose(np.asarray(stored, dtype=np.float64), rows, atol=1e-9):
            raise UserError(f"{p}: {table}.{key} did not read back as written")
        os.replace(tmp, p)
    except OSError as e:
        raise UserError(f"{p}: cannot be written: {e.strerror or e}") from None
    finally:
        if tmp and os.path.exists(tmp):
            os.unlink(tmp)
    return rows


def toml_matrix(key: str, matrix: npt.ArrayLike) -> str:
    """`key = [...]`: a 4x4 matrix as TOML, one row a line, 6 decimals (as `write_matrix` writes it)."""
    rows = np.round(np.asarray(matrix, dtype=np.float64), 6) + 0.0  # no "-0.000000"
    body = ",\n".join("    [" + ", ".join(f"{v:.6f}" for v in row) + "]" for row in rows)
    return f"{key} = [\n{body}\n]"


def _replace(text: str, table: str, key: str, rows: list[list[float]]) -> str:
    """`text` with `key = rows` in `[table]`: in place of the old value's lines, else right below the
    table's header (above the comment that describes its first key), else in a new table at the end."""
    value = toml_matrix(key, rows).splitlines()
    lines = text.splitlines()
    current, depth, start, first, stop = "", 0, None, None, None
    for i, line in enumerate(lines):
        code = _code(line)
        header = _HEADER.match(code) if depth == 0 else None
        if header:
            name = ".".join(part.strip() for part in header.group(2).split("."))
            current = name if header.group(1) == "[" else f"[[{name}]]"
            if current == table and start is None:
                start = i
            continue
        if first is None and depth == 0 and current == table and re.match(rf"\s*{re.escape(key)}\s*=", code):
            first = i
        depth = max(0, depth + code.count("[") - code.count("]"))
        if first is not None and stop is None and depth == 0:
            stop = i  # the old value may span lines: it ends where its brackets close
    if first is not None and stop is not None:
        return "\n".join(lines[:first] + value + lines[stop + 1 :]) + "\n"
    if start is None:
        return "\n".join([*lines, "", f"[{table}]", *value]) + "\n"
    return "\n".join(lines[: start + 1] + value + lines[start + 1 :]) + "\n"


def _code(line: str) -> str:
    """A TOML line without its comment and with the text of its strings blanked (so that brackets and `#`
    inside strings are not counted)."""
    out, quote, i = [], "", 0
    while i < len(line):
        ch = line[i]
        if quote:
            if ch == "\\" and quote == '"':
                i += 2
                continue
            if ch == quote:
                quote = ""
                out.append(ch)
        elif ch in "\"'":
            quote = ch
            out.append(ch)
        elif ch == "#":
            break
        else:
            out.append(ch)
        i += 1
    return "".join(out)
