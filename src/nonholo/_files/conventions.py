"""What every file nonholo writes records about itself (CF-1.10 global attributes).

Each netCDF file and zarr store nonholo writes has the global attributes

- ``Conventions``: ``"CF-1.10"``;
- ``title``: one line on what the file holds;
- ``history``: one line per program that wrote it, oldest first, each an ISO-8601 UTC
  timestamp, ``nonholo``, its version and the writer (``2026-12-21T21:30:00Z nonholo 0.1.0
  sweep``); a file made from another (``nonholo export``) keeps the lines of its source;
- ``nonholo_version``, ``jax_version``, ``diffrax_version``, ``equinox_version``: the
  versions that computed the data (`versions`);

and each of its variables and coordinates ``units`` (``"1"`` where dimensionless, flags and
status codes included, which also carry ``flag_values`` / ``flag_meanings``) and
``long_name``.
"""

from __future__ import annotations

import datetime as _dt
import importlib.metadata
from collections.abc import Mapping

#: The CF version the files follow.
CONVENTIONS = "CF-1.10"

#: Root attributes that must agree before a store is resumed.
VERSION_KEYS = ("nonholo_version", "jax_version", "diffrax_version", "equinox_version")


def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover - not installed
        return "unknown"


def versions() -> dict[str, str]:
    """The versions a file records (and a store's resume must match)."""
    return {f"{d}_version": _version(d) for d in ("nonholo", "jax", "diffrax", "equinox")}


def utc_timestamp(when: _dt.datetime | None = None) -> str:
    """``when`` (default: now) as ISO-8601 UTC to the second: ``2026-12-21T21:30:00Z``."""
    when = _dt.datetime.now(_dt.UTC) if when is None else when.astimezone(_dt.UTC)
    return when.strftime("%Y-%m-%dT%H:%M:%SZ")


def history_entry(writer: str, when: _dt.datetime | None = None) -> str:
    """One ``history`` line: ``<timestamp> nonholo <version> <writer>``."""
    return f"{utc_timestamp(when)} nonholo {_version('nonholo')} {writer}"


def append_history(history: str | None, writer: str, when: _dt.datetime | None = None) -> str:
    """``history`` (a file's earlier lines, or None) with a line for ``writer`` appended."""
    entry = history_entry(writer, when)
    history = str(history or "").rstrip("\n")
    return f"{history}\n{entry}" if history else entry


def global_attrs(
    title: str,
    writer: str,
    *,
    history: str | None = None,
    when: _dt.datetime | None = None,
) -> dict[str, str]:
    """The global attributes of a file that ``writer`` (a command or function name, e.g.
    ``"sweep"``) makes at ``when`` (default: now): ``Conventions``, ``title``, ``history``
    (``history``'s lines, then one for this writer) and the `versions` computing it."""
    return {
        "Conventions": CONVENTIONS,
        "title": str(title),
        "history": append_history(history, writer, when),
        **versions(),
    }


def derived_attrs(attrs: Mapping, writer: str, *, title: str | None = None) -> dict:
    """The global attributes of a file made from another nonholo file (attributes
    ``attrs``): those, its versions included (they computed the data), with ``Conventions``
    set and a ``history`` line for ``writer`` appended."""
    out = dict(attrs)
    out["Conventions"] = CONVENTIONS
    if title is not None or "title" not in out:
        out["title"] = str(title or f"nonholo {writer} output")
    out["history"] = append_history(out.get("history"), writer)
    return out
