"""Cp and Ct of a rotor, bilinear in (tip-speed ratio, pitch): the one lookup the plant's
rotors (``windfarm_apc.base.rotor``) and the turbines' own estimators share
(docs/physics.md, "Rotor performance tables"). Pure numpy, no I/O beyond loading the shipped
table through ``dtu10mw``.
"""

from __future__ import annotations

from array import array

import numpy as np

from windfarm_apc.base import dtu10mw
from windfarm_apc.base.dtu10mw import RotorPerformanceTables


class RotorCoefficients:
    """Cp and Ct of a rotor, bilinear in (tip-speed ratio, pitch) on a regular grid.

    Built from ``dtu10mw.rotor_performance_tables()`` by default. Outside the table the inputs
    are clamped to its edge and flagged: nothing is extrapolated silently. Negative Cp (high
    tip-speed ratio: the rotor brakes) is kept as tabulated.
    """

    def __init__(self, tables: RotorPerformanceTables | None = None) -> None:
        if tables is None:
            tables = dtu10mw.rotor_performance_tables()
        tsr = np.asarray(tables.tip_speed_ratio, dtype=float)
        pitch = np.asarray(tables.pitch_deg, dtype=float)
        cp = np.asarray(tables.cp, dtype=float)
        ct = np.asarray(tables.ct, dtype=float)
        for name, axis in (("tip_speed_ratio", tsr), ("pitch_deg", pitch)):
            if axis.ndim != 1 or axis.size < 2:
                raise ValueError(f"tables.{name}: need a 1-D axis of at least 2 points")
            steps = np.diff(axis)
            if not (np.all(steps > 0) and np.allclose(steps, steps[0], rtol=1e-9, atol=1e-12)):
                raise ValueError(f"tables.{name}: the axis must be increasing and evenly spaced")
        for name, block in (("cp", cp), ("ct", ct)):
            if block.shape != (tsr.size, pitch.size):
                raise ValueError(
                    f"tables.{name}: shape {block.shape}, expected {(tsr.size, pitch.size)}"
                )
            if not np.all(np.isfinite(block)):
                raise ValueError(f"tables.{name}: non-finite entries")
        self.tip_speed_ratio = tsr
        self.pitch_deg = pitch
        self.cp_table = cp
        self.ct_table = ct
        self._tsr0 = float(tsr[0])
        self._dtsr = float(tsr[1] - tsr[0])
        self._n_pitch = pitch.size
        # Grid coordinates of (tsr, pitch) as the two rows of one array: xy = v * scale - offset.
        self._scale = np.array([[1.0 / self._dtsr], [1.0 / float(pitch[1] - pitch[0])]])
        self._offset = np.array([[tsr[0]], [pitch[0]]]) * self._scale
        self._upper = np.array([[tsr.size - 1.0], [pitch.size - 1.0]])
        # Per-cell bilinear coefficients, value = a + b fx + c fy + d fx fy, on the grid padded
        # by one edge-replicated row and column so that a point on the upper edge (fraction 0
        # in the padded cell) needs no special case. Rows: flat cell index i * n_pitch + j.
        self._cells_cp = _cell_coefficients(cp)
        self._cells_cp_ct = np.ascontiguousarray(
            np.concatenate([self._cells_cp, _cell_coefficients(ct)], axis=1)
        )
        # The cells as lists and the grid as floats for the scalar twins, made on first use.
        self._cells_cp_rows: array | None = None  # flat (a, b, c, d) per cell
        self._cells_cp_ct_rows: array = array("d")  # flat (cp's a..d, ct's a..d) per cell
        self._scalar_grid: tuple = ()

    @property
    def tip_speed_ratio_range(self) -> tuple[float, float]:
        return float(self.tip_speed_ratio[0]), float(self.tip_speed_ratio[-1])

    @property
    def pitch_range_deg(self) -> tuple[float, float]:
        return float(self.pitch_deg[0]), float(self.pitch_deg[-1])

    def lookup(self, tip_speed_ratio, pitch_deg) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(cp, ct, out_of_range) for arrays of tip-speed ratio and pitch [deg] (broadcast).

        ``out_of_range`` is True where an input was outside the table and got clamped to it.
        """
        tsr, pitch = np.broadcast_arrays(
            np.asarray(tip_speed_ratio, dtype=float), np.asarray(pitch_deg, dtype=float)
        )
        if not (np.all(np.isfinite(tsr)) and np.all(np.isfinite(pitch))):
            raise ValueError("tip_speed_ratio and pitch_deg must be finite")
        shape = tsr.shape
        cp, ct, _, out = self._cp_ct(tsr.reshape(-1), pitch.reshape(-1))
        return cp.reshape(shape), ct.reshape(shape), out.reshape(shape)

    def cp_and_slope(self, tip_speed_ratio: float, pitch_deg: float):
        """(cp, dcp/dlambda, tip-speed ratio clamped to the table, out_of_range) of one point.

        Plain Python floats, for one turbine's per-sample arithmetic (an estimator's model and
        its Jacobian): the same cell coefficients and the same operations as the plant's
        vectorised lookup, so ``cp`` equals it bit for bit. The slope is the bilinear cell's
        ``dcp/dlambda`` at this pitch, 0 where the tip-speed ratio was clamped (the clamped
        value does not move with it).
        """
        scale_x, scale_y, offset_x, offset_y, upper_x, upper_y = self._scalar_tables()
        x = tip_speed_ratio * scale_x - offset_x
        y = pitch_deg * scale_y - offset_y
        out_x = x < 0.0 or x > upper_x
        out_of_range = out_x or y < 0.0 or y > upper_y
        x = min(max(x, 0.0), upper_x)
        y = min(max(y, 0.0), upper_y)
        i = int(x)
        j = int(y)
        fx = x - i
        fy = y - j
        k = (i * self._n_pitch + j) * 4
        a, b, c, d = self._cells_cp_rows[k : k + 4]
        cp = d * fy
        cp += b
        cp *= fx
        cp += a
        cp += c * fy
        slope = 0.0 if out_x else (b + d * fy) * scale_x
        return cp, slope, x * self._dtsr + self._tsr0, out_of_range

    def cp_ct(self, tip_speed_ratio: float, pitch_deg: float) -> tuple[float, float, float, bool]:
        """(cp, ct, tip-speed ratio clamped to the table, out_of_range) of one point.

        Plain Python floats, the scalar twin of the vectorised ``_cp_ct`` (one turbine's own
        rotor, ``rotor.ScalarRotor``): the same cell coefficients and the same operations in
        the same order, so all four equal it bit for bit. The clamps keep numpy's choice on a
        tie (the bound), so even the sign of a zero is the same.
        """
        cell, fx, fy, tsr_clamped, out_of_range = self._scalar_cell(tip_speed_ratio, pitch_deg)
        k = cell * 8
        a, b, c, d, a_ct, b_ct, c_ct, d_ct = self._cells_cp_ct_rows[k : k + 8]
        cp = d * fy
        cp += b
        cp *= fx
        cp += a
        cp += c * fy
        ct = d_ct * fy
        ct += b_ct
        ct *= fx
        ct += a_ct
        ct += c_ct * fy
        return cp, ct, tsr_clamped, out_of_range

    def _cp_scalar(self, tip_speed_ratio: float, pitch_deg: float) -> tuple[float, float]:
        """(cp, tip-speed ratio clamped to the table) of one point: the scalar twin of ``_cp``
        (no range flag), bit for bit."""
        cell, fx, fy, tsr_clamped, _ = self._scalar_cell(tip_speed_ratio, pitch_deg)
        k = cell * 4
        a, b, c, d = self._cells_cp_rows[k : k + 4]
        cp = d * fy
        cp += b
        cp *= fx
        cp += a
        cp += c * fy
        return cp, tsr_clamped

    def _scalar_cell(self, tip_speed_ratio: float, pitch_deg: float):
        """(cell index, fraction along the tip-speed ratio, along the pitch, tip-speed ratio
        clamped to the table, out_of_range) of one point: the grid step of ``_cells`` in
        floats, its clamps keeping numpy's choice on a tie (the bound, so the sign of a zero)."""
        scale_x, scale_y, offset_x, offset_y, upper_x, upper_y = self._scalar_tables()
        x = tip_speed_ratio * scale_x - offset_x
        y = pitch_deg * scale_y - offset_y
        out_of_range = x < 0.0 or x > upper_x or y < 0.0 or y > upper_y
        x = x if x > 0.0 else 0.0
        x = x if x < upper_x else upper_x
        y = y if y > 0.0 else 0.0
        y = y if y < upper_y else upper_y
        i = int(x)
        j = int(y)
        return i * self._n_pitch + j, x - i, y - j, x * self._dtsr + self._tsr0, out_of_range

    def _scalar_tables(self) -> tuple:
        """The grid's constants as floats and the cells as flat arrays of doubles (8 bytes a
        value: a list of Python floats costs 32, about 2 MB more in each agent), made on
        first scalar use."""
        if self._cells_cp_rows is None:
            self._cells_cp_ct_rows = array("d", self._cells_cp_ct.ravel())
            self._cells_cp_rows = array("d", self._cells_cp.ravel())
            self._scalar_grid = (
                float(self._scale[0, 0]),
                float(self._scale[1, 0]),
                float(self._offset[0, 0]),
                float(self._offset[1, 0]),
                float(self._upper[0, 0]),
                float(self._upper[1, 0]),
            )
        return self._scalar_grid

    # The two hot-path variants below take 1-D float arrays and avoid every avoidable numpy
    # call (a 3-turbine plant step is dominated by per-call overhead, not by arithmetic).
    def _cells(self, tsr: np.ndarray, pitch: np.ndarray, cells: np.ndarray, flag: bool):
        xy = np.array((tsr, pitch))
        xy *= self._scale
        xy -= self._offset
        out_of_range = ((xy < 0.0) | (xy > self._upper)).any(axis=0) if flag else None
        np.maximum(xy, 0.0, out=xy)
        np.minimum(xy, self._upper, out=xy)
        ij = xy.astype(np.intp)
        fraction = xy - ij
        k = ij[0] * self._n_pitch
        k += ij[1]
        rows = cells.take(k, axis=0)
        tsr_clamped = xy[0] * self._dtsr
        tsr_clamped += self._tsr0
        return rows, fraction[0], fraction[1], tsr_clamped, out_of_range

    def _cp(self, tsr: np.ndarray, pitch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(cp, tip-speed ratio clamped to the table), no range flag."""
        rows, fx, fy, tsr_clamped, _ = self._cells(tsr, pitch, self._cells_cp, False)
        cp = rows[:, 3] * fy
        cp += rows[:, 1]
        cp *= fx
        cp += rows[:, 0]
        cp += rows[:, 2] * fy
        return cp, tsr_clamped

    def _cp_ct(self, tsr: np.ndarray, pitch: np.ndarray):
        """(cp, ct, tip-speed ratio clamped to the table, out_of_range)."""
        rows, fx, fy, tsr_clamped, out_of_range = self._cells(tsr, pitch, self._cells_cp_ct, True)
        fx = fx[:, None]
        fy = fy[:, None]
        c = rows[:, 3::4] * fy
        c += rows[:, 1::4]
        c *= fx
        c += rows[:, 0::4]
        c += rows[:, 2::4] * fy
        return c[:, 0], c[:, 1], tsr_clamped, out_of_range


def _cell_coefficients(block: np.ndarray) -> np.ndarray:
    """(n_tsr * n_pitch, 4) bilinear coefficients (a, b, c, d) of each padded grid cell."""
    padded = np.pad(block, ((0, 1), (0, 1)), mode="edge")
    v00 = padded[:-1, :-1]
    v01 = padded[:-1, 1:]  # next pitch
    v10 = padded[1:, :-1]  # next tip-speed ratio
    v11 = padded[1:, 1:]
    coefficients = np.stack([v00, v10 - v00, v01 - v00, v11 - v10 - v01 + v00], axis=-1)
    return np.ascontiguousarray(coefficients.reshape(-1, 4))
