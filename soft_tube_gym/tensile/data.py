"""Tensile-test data: a CSV of ``mode, stretch, nominal_stress_<unit>`` rows.

The columns: ``mode`` (``uniaxial``, ``equibiaxial`` or ``pure_shear``), ``stretch`` (the
stretch in the loaded direction, dimensionless) and the nominal (first Piola-Kirchhoff) stress
in a column whose name carries its unit: ``nominal_stress_pa``, ``nominal_stress_kpa`` or
``nominal_stress_mpa``. Lines starting with ``#`` are comments. Any subset of the modes may be
given; within a mode the stretches must increase and the stresses be finite and ``>= 0``.
A bad file raises :class:`DataError` naming the line.

**Loading-unloading cycles.** A file with a ``cycle`` column (an integer label per row) holds
cyclic tests: each mode's rows, in the file's order, are one path of stretches that go up and
down (load, unload, reload further, ...). Its points on the virgin curve (the primary loading:
a stretch above every earlier one of that mode) are the ``modes`` a strain energy is fitted
to; the whole path is kept in ``paths`` for the softening fit
(:func:`soft_tube_gym.tensile.fit.fit_damage`).
"""

from __future__ import annotations

import csv
import hashlib
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

MODES = ("uniaxial", "equibiaxial", "pure_shear")
#: Stress column names and their factor to Pa.
UNITS = {"nominal_stress_pa": 1.0, "nominal_stress_kpa": 1e3, "nominal_stress_mpa": 1e6}


class DataError(ValueError):
    """A tensile-data file that cannot be used; the message names the file and the line."""


@dataclass(frozen=True)
class TensileData:
    """Tensile tests by mode: ``stretch`` (dimensionless) and ``stress_pa`` (nominal, Pa).

    :param modes: mode name -> ``(stretch, stress_pa)`` arrays, increasing in stretch.
    :param source: where the data came from (a path, or a description).
    :param sha256: the SHA-256 of the file's bytes (empty if not from a file).
    """

    modes: dict[str, tuple[NDArray, NDArray]]
    source: str = ""
    sha256: str = ""
    #: cyclic data (a ``cycle`` column): mode -> ``(stretch, stress_pa, cycle)`` in the file's
    #: order, the whole loading-unloading path; empty for monotonic data
    paths: dict[str, tuple[NDArray, NDArray, NDArray]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.modes:
            raise DataError(f"{self.source or 'tensile data'}: no data rows")
        for mode in self.modes:
            if mode not in MODES:
                raise DataError(f"unknown mode {mode!r}; modes are {list(MODES)}")

    @property
    def n_points(self) -> int:
        return sum(len(s) for s, _ in self.modes.values())


def load_csv(path: str | Path) -> TensileData:
    """Read and validate a tensile-data CSV (see the module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: no such file")
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8-sig")  # a byte-order mark (Excel's "CSV UTF-8") is dropped
    except UnicodeDecodeError:
        raise DataError(f"{path}: not a UTF-8 text file") from None
    return parse(text, str(path), hashlib.sha256(raw).hexdigest())


def parse(text: str, source: str = "<text>", sha256: str = "") -> TensileData:
    """Parse the text of a tensile-data CSV; ``source`` names it in errors."""
    lines = [(i + 1, line) for i, line in enumerate(text.splitlines())]
    body = [(n, line) for n, line in lines if line.strip() and not line.lstrip().startswith("#")]
    if not body:
        raise DataError(f"{source}: no header line (mode,stretch,nominal_stress_<unit>)")
    n_head, head = body[0]
    header = [h.strip() for h in next(csv.reader([head]))]
    missing = [c for c in ("mode", "stretch") if c not in header]
    stress_cols = [h for h in header if h.startswith("nominal_stress")]
    if missing:
        raise DataError(f"{source}, line {n_head}: missing column(s) {missing} in {header}")
    if len(stress_cols) != 1:
        raise DataError(
            f"{source}, line {n_head}: need exactly one stress column, one of "
            f"{list(UNITS)}; got {stress_cols or header}"
        )
    if stress_cols[0] not in UNITS:
        raise DataError(
            f"{source}, line {n_head}: unknown stress unit in {stress_cols[0]!r}; use one of "
            f"{list(UNITS)}"
        )
    factor = UNITS[stress_cols[0]]
    i_mode, i_stretch, i_stress = (header.index(c) for c in ("mode", "stretch", stress_cols[0]))
    i_cycle = header.index("cycle") if "cycle" in header else None
    rows: dict[str, list[tuple[float, float]]] = {}
    paths: dict[str, list[tuple[float, float, int]]] = {}
    for n, line in body[1:]:
        cells = [c.strip() for c in next(csv.reader([line]))]
        if len(cells) != len(header):
            raise DataError(
                f"{source}, line {n}: {len(cells)} fields, the header has {len(header)}"
            )
        mode = cells[i_mode]
        if mode not in MODES:
            raise DataError(f"{source}, line {n}: unknown mode {mode!r}; modes are {list(MODES)}")
        try:
            stretch, stress = float(cells[i_stretch]), float(cells[i_stress])
        except ValueError:
            raise DataError(
                f"{source}, line {n}: stretch and stress must be numbers: {line!r}"
            ) from None
        if not (math.isfinite(stretch) and math.isfinite(stress)):
            raise DataError(f"{source}, line {n}: stretch and stress must be finite: {line!r}")
        if stretch <= 0:
            raise DataError(f"{source}, line {n}: a stretch must be > 0, got {stretch}")
        if stress < 0:
            raise DataError(
                f"{source}, line {n}: a nominal stress must be >= 0 (tension tests), got {stress}"
            )
        previous = rows.get(mode)
        if i_cycle is not None:
            try:
                cycle = int(cells[i_cycle])
            except ValueError:
                raise DataError(
                    f"{source}, line {n}: cycle must be an integer label, got {cells[i_cycle]!r}"
                ) from None
            paths.setdefault(mode, []).append((stretch, stress * factor, cycle))
            if previous and stretch <= previous[-1][0]:
                continue  # unloading or reloading below the largest stretch so far
        elif previous and stretch <= previous[-1][0]:
            raise DataError(
                f"{source}, line {n}: {mode} stretches must increase, got {stretch} after "
                f"{previous[-1][0]} (loading-unloading data need a cycle column)"
            )
        rows.setdefault(mode, []).append((stretch, stress * factor))
    if not rows:
        raise DataError(f"{source}: no data rows after the header")
    modes = {
        m: (np.array([r[0] for r in rows[m]]), np.array([r[1] for r in rows[m]]))
        for m in MODES
        if m in rows
    }
    cyclic = {
        m: (
            np.array([r[0] for r in paths[m]]),
            np.array([r[1] for r in paths[m]]),
            np.array([r[2] for r in paths[m]]),
        )
        for m in MODES
        if m in paths
    }
    return TensileData(modes, source, sha256, cyclic)


def treloar() -> TensileData:
    """Treloar's 1944 vulcanised-rubber data (uniaxial, equibiaxial, pure shear), shipped as
    ``soft_tube_gym/tensile/data/treloar_1944.csv`` with its citation."""
    return _shipped("treloar_1944.csv")


def synthetic_mullins() -> TensileData:
    """The synthetic loading-unloading cycles of :mod:`soft_tube_gym.tensile.synthetic`
    (for tests and examples only: not a measurement), shipped as
    ``soft_tube_gym/tensile/data/synthetic_mullins_uniaxial.csv``."""
    return _shipped("synthetic_mullins_uniaxial.csv")


def _shipped(name: str) -> TensileData:
    path = resources.files("soft_tube_gym.tensile").joinpath(f"data/{name}")
    raw = path.read_bytes()
    return parse(raw.decode("utf-8"), name, hashlib.sha256(raw).hexdigest())
