"""Sphinx directives that build the catalogue reference from the package itself.

``.. lensmc-columns:: COLUMNS`` renders a table of the catalogue columns named by an
attribute of :mod:`lensmc.pipeline` (``COLUMNS`` or ``CHAIN_COLUMNS``), and
``.. lensmc-flags::`` one of :data:`lensmc.pipeline.ALL_FLAGS`. The tables are made at
build time, so the documentation cannot drift from the catalogue the code writes.

Column entries may be tuples ``(name, dtype, unit, description, ...)`` or objects with
``name``, ``dtype``, ``unit`` and ``description`` attributes. Flags may map a name to its
bit value, or to an object with a ``value`` (or ``bit``) and a ``description``.
"""

from __future__ import annotations

import importlib
from typing import Any, List, Optional, Sequence, Tuple

from docutils import nodes
from docutils.parsers.rst import Directive
from sphinx.application import Sphinx

#: dtype codes of the column tables, as a reader knows them.
_DTYPES = {"f8": "float64", "f4": "float32", "i8": "int64", "i4": "int32", "i2": "int16",
           "u1": "uint8", "b1": "bool"}


def _field(entry: Any, name: str, index: int) -> Any:
    """Attribute `name` of an entry, or its item `index` when it is a tuple."""
    if isinstance(entry, (tuple, list)):
        return entry[index] if index < len(entry) else ""
    return getattr(entry, name, "")


def _table(headers: Sequence[str], rows: Sequence[Sequence[str]],
           widths: Sequence[int]) -> nodes.table:
    """A docutils table with one header row."""
    table = nodes.table()
    group = nodes.tgroup(cols=len(headers))
    table += group
    for width in widths:
        group += nodes.colspec(colwidth=width)

    def row(cells: Sequence[str], literal_first: bool) -> nodes.row:
        line = nodes.row()
        for k, text in enumerate(cells):
            entry = nodes.entry()
            content = nodes.literal(text=text) if literal_first and k == 0 else nodes.Text(text)
            entry += nodes.paragraph("", "", content)
            line += entry
        return line

    head = nodes.thead()
    head += row(headers, literal_first=False)
    group += head
    body = nodes.tbody()
    for cells in rows:
        body += row(cells, literal_first=True)
    group += body
    return table


def column_rows(columns: Sequence[Any]) -> List[Tuple[str, str, str, str]]:
    """(name, type, unit, description) of each column entry."""
    rows = []
    for entry in columns:
        dtype = str(_field(entry, "dtype", 1))
        rows.append((str(_field(entry, "name", 0)), _DTYPES.get(dtype, dtype),
                     str(_field(entry, "unit", 2)), str(_field(entry, "description", 3))))
    return rows


def flag_rows(flags: Any, engine: Any) -> List[Tuple[str, str, str, str, str]]:
    """(name, bit, value, set by, description) of each flag, in bit order."""
    rows = []
    for name, entry in flags.items():
        value = entry if isinstance(entry, int) else getattr(entry, "value",
                                                             getattr(entry, "bit", None))
        if not isinstance(value, int) or value <= 0 or value & (value - 1):
            raise ValueError(f"flag {name}: {entry!r} is not a single bit")
        description = "" if isinstance(entry, int) else str(getattr(entry, "description", ""))
        source = "engine" if name in engine else "pipeline"
        rows.append((name, str(value.bit_length() - 1), f"0x{value:x}", source, description))
    return sorted(rows, key=lambda r: int(r[1]))


class ColumnsDirective(Directive):
    """``.. lensmc-columns:: NAME``: the columns in ``lensmc.pipeline.NAME``."""

    required_arguments = 1

    def run(self) -> List[nodes.Node]:
        pipeline = importlib.import_module("lensmc.pipeline")
        columns = getattr(pipeline, self.arguments[0])
        return [_table(("Column", "Type", "Unit", "Description"), column_rows(columns),
                       (22, 9, 9, 60))]


class FlagsDirective(Directive):
    """``.. lensmc-flags::``: every FIT_FLAGS bit (``lensmc.pipeline.ALL_FLAGS``)."""

    def run(self) -> List[nodes.Node]:
        pipeline = importlib.import_module("lensmc.pipeline")
        engine = importlib.import_module("lensmc").MEASUREMENT_FLAGS
        rows = flag_rows(pipeline.ALL_FLAGS, engine)
        with_descriptions = any(r[4] for r in rows)
        headers: Tuple[str, ...] = ("Flag", "Bit", "Value", "Set by")
        widths: Tuple[int, ...] = (24, 5, 10, 10)
        if with_descriptions:
            headers, widths = headers + ("Meaning",), widths + (50,)
        return [_table(headers, [r[:len(headers)] for r in rows], widths)]


def setup(app: Sphinx) -> dict[str, Optional[object]]:
    """Register the directives."""
    app.add_directive("lensmc-columns", ColumnsDirective)
    app.add_directive("lensmc-flags", FlagsDirective)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
