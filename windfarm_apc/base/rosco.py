"""NREL ROSCO as a turbine's controller: the compiled ``libdiscon.so`` of the ``rosco`` wheel,
called every sample through its DISCON (avrSWAP) interface, the one OpenFAST uses.

No part of ROSCO is re-implemented here: ``DisconLibrary`` is a thin ctypes call of the
library's ``DISCON`` entry point (the call ``rosco.toolbox.control_interface`` makes, with its
avrSWAP indices), and ``RoscoController`` maps the farm's demand to ROSCO's power rating
(docs/rosco.md for the equations and their limits).

**One library instance per turbine.** ROSCO keeps its state in the Fortran module's SAVE
variables: one loaded copy of the library is one controller. ``DisconLibrary`` therefore
copies the ``.so`` into its own working directory and loads that copy, so several turbines in
one process (the in-process simulator) each have their own state; an agent process has one.

**How R reaches ROSCO.** ROSCO 2.10 takes the rating three ways (``PRC_Comm``): constants
read from DISCON.IN, open-loop tables read from a file, or ZeroMQ. The wheel's library is built
without ROSCO's ZeroMQ client (``PRC_Comm = 2`` needs ``ZMQ_Mode = 1``, whose ``UpdateZeroMQ``
returns "The ZeroMQ client has not been properly installed"), and the file is read once. With
``PRC_Comm = 0`` ROSCO copies its constants ``CntrPar%PRC_R_Torque`` / ``CntrPar%PRC_R_Pitch``
into ``LocalVar%PRC_R_*`` at every call (``PowerControlSetpoints``, ControllerBlocks.f90) and
acts on those copies: a new rating is written into the two constants, in the loaded copy's
memory, before the call, as ROSCO's ZeroMQ client writes ``LocalVar%ZMQ_R_*`` for
``PRC_Comm = 2``. Where they are is found once per process (``RoscoLayout``): the library's
symbol table names ROSCO's state (``cntrpar``, ``localvar``, ``objinst``: the SAVE variables
of ``DISCON``), and a probe instance started with two marked ratings finds the two fields,
then checks that a rating written there is the one ROSCO acts on at its next call. The same
symbols give the controller's state for a re-stepped tick: ``LocalVar`` and ``objInst``, what
ROSCO's own checkpoint (``iStatus = -8``, ``WriteRestartFile``) writes, copied in memory.
docs/rosco.md, "How R reaches the library", has the costs measured against ROSCO's restart.
"""

from __future__ import annotations

import ctypes
import dataclasses
import logging
import math
import re
import shutil
import struct
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from windfarm_apc.base import dtu10mw
from windfarm_apc.base.turbine_controller import TurbineCommands, TurbineMeasurements

logger = logging.getLogger(__name__)

AVR_SIZE = 3000  # ROSCO reads up to avrSWAP(1018) with the extended interface
CHAR_BUFFER = 500
MESSAGE_SIZE = 1000
# R is not rounded: a new rating costs one store in ROSCO's memory (docs/rosco.md, "How R
# reaches the library"); a step > 0 rounds it down, a period > 0 holds it between changes
RATING_STEP = 0.0
RATING_PERIOD_S = 0.0
# At exactly PRC_R_Pitch = 1 ROSCO skips reading its R -> pitch table (ReadSetParameters.f90)
# while still interpolating it: the greedy rating is written as this.
R_PITCH_GREEDY = 0.9999
STATUS_FIRST, STATUS_RUN, STATUS_LAST = 0, 1, -1


class RoscoError(RuntimeError):
    """ROSCO refused a call (``aviFAIL < 0``) or the library is missing or unusable."""


def rosco_data_dir() -> Path:
    """The DTU 10 MW's ROSCO files (DISCON.IN, Cp surface, tuning.yaml)."""
    return dtu10mw.data_dir() / "rosco"


def library_path() -> Path:
    """``libdiscon.so`` of the installed ``rosco`` wheel; RoscoError without the extra."""
    try:
        import rosco
    except ImportError as exc:  # the optional extra
        raise RoscoError(
            "turbine_controller kind 'rosco' needs the rosco extra: pip install -e '.[rosco]'"
        ) from exc
    path = Path(str(getattr(rosco, "discon_lib_path", "") or ""))
    if not path.is_file():
        raise RoscoError(f"the rosco package has no libdiscon library ({path})")
    return path


_RUNTIME_LOADED: list = []


def _load_runtime(library: Path) -> None:
    """Load the wheel's Fortran runtime (``rosco.libs``) once, by absolute path: the library's
    RPATH finds it only beside the installed copy, and the per-instance copies live elsewhere.
    The runtime holds no controller state; the controller's own state is in each copy."""
    if _RUNTIME_LOADED:
        return
    libs = library.parent.parent.parent / "rosco.libs"
    names = sorted(libs.glob("*.so*")) if libs.is_dir() else []
    # quadmath and mvec before gfortran, which needs them
    for path in sorted(names, key=lambda p: "gfortran" in p.name):
        _RUNTIME_LOADED.append(ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL))
    _RUNTIME_LOADED.append(True)


def set_discon_value(text: str, name: str, value: float) -> str:
    """DISCON.IN text with ``name``'s value replaced (ROSCO's layout: value, then ``! name``);
    an ``int`` is written as an integer (ROSCO's flags), a float with six decimals."""
    pattern = re.compile(rf"^(\s*)(\S+)(\s+!\s*{re.escape(name)}\b)", re.MULTILINE)
    written = (
        str(value) if isinstance(value, int) and not isinstance(value, bool) else f"{value:.6f}"
    )
    new, n = pattern.subn(lambda m: f"{m.group(1)}{written}{m.group(3)}", text, count=1)
    if n != 1:
        raise ValueError(f"DISCON.IN has no line for {name}")
    return new


# --- where ROSCO keeps its state in a loaded copy ---

# two marked ratings the probe instance starts with; exact in DISCON.IN's six decimals
_PROBE_R_TORQUE, _PROBE_R_PITCH = 0.515151, 0.727272
_CHECK_R_TORQUE, _CHECK_R_PITCH = 0.8125, 0.3125  # written, then read back as ROSCO's


def elf_symbols(path: Path) -> dict[str, tuple[int, int]]:
    """``name -> (address, size)`` of an ELF64 little-endian shared library's symbol table
    (``.symtab``, which the wheel's ``libdiscon.so`` keeps; ``.dynsym`` has only ``DISCON``)."""
    data = path.read_bytes()
    if data[:4] != b"\x7fELF" or data[4] != 2 or data[5] != 1:
        raise RoscoError(f"{path} is not a 64-bit little-endian ELF library")
    (shoff,) = struct.unpack_from("<Q", data, 0x28)
    shentsize, shnum = struct.unpack_from("<HH", data, 0x3A)
    sections = [
        struct.unpack_from("<IIQQQQIIQQ", data, shoff + i * shentsize) for i in range(shnum)
    ]
    symbols: dict[str, tuple[int, int]] = {}
    for _name, kind, _f, _a, offset, size, link, _i, _al, entsize in sections:
        if kind != 2:  # SHT_SYMTAB
            continue
        strings = sections[link][4]
        for at in range(offset, offset + size, entsize or 24):
            name_at, _info, _other, _shndx, value, length = struct.unpack_from("<IBBHQQ", data, at)
            start = strings + name_at
            name = data[start : data.index(b"\0", start)].decode(errors="replace")
            symbols[name] = (value, length)
    return symbols


@dataclass(frozen=True)
class RoscoLayout:
    """Where a copy of the library keeps ROSCO's state, as offsets from its load address.

    ``cntrpar`` / ``localvar`` / ``objinst``: the SAVE variables ``CntrPar``, ``LocalVar`` and
    ``objInst`` of ROSCO's ``DISCON`` (address, size); ``*_r_torque`` / ``*_r_pitch``: the
    offsets of ``PRC_R_Torque`` and ``PRC_R_Pitch`` (REAL(8)) in ``CntrPar`` and ``LocalVar``.
    """

    discon: int
    cntrpar: tuple[int, int]
    localvar: tuple[int, int]
    objinst: tuple[int, int]
    cntrpar_r_torque: int = -1
    cntrpar_r_pitch: int = -1
    localvar_r_torque: int = -1
    localvar_r_pitch: int = -1


_LAYOUTS: dict[Path, RoscoLayout] = {}


def _static_variable(symbols: dict, name: str, path: Path) -> tuple[int, int]:
    found = [v for k, v in symbols.items() if re.fullmatch(rf"{name}\.\d+", k)]
    if len(found) != 1 or found[0][1] <= 0:
        raise RoscoError(
            f"{path.name}: no single SAVE variable '{name}' in its symbol table (found "
            f"{len(found)}); this build of ROSCO cannot take a rating at run time"
        )
    return found[0]


def _unique_offset(buffer: bytes, value: float, what: str) -> int:
    pattern = struct.pack("<d", value)
    first = buffer.find(pattern)
    if first < 0 or buffer.find(pattern, first + 1) >= 0:
        raise RoscoError(f"the probe found {what} = {value} not exactly once in ROSCO's state")
    return first


def rosco_layout(path: Path | None = None) -> RoscoLayout:
    """The layout of ``path`` (the wheel's library by default), probed once per process:
    a probe instance starts with the marked ratings, the two fields are where those values
    are, and a rating written there must be ROSCO's own on the next call. RoscoError if not."""
    source = library_path() if path is None else path
    if source in _LAYOUTS:
        return _LAYOUTS[source]
    symbols = elf_symbols(source)
    if "DISCON" not in symbols:
        raise RoscoError(f"{source.name} has no DISCON entry point")
    bare = RoscoLayout(
        discon=symbols["DISCON"][0],
        cntrpar=_static_variable(symbols, "cntrpar", source),
        localvar=_static_variable(symbols, "localvar", source),
        objinst=_static_variable(symbols, "objinst", source),
    )
    text = (rosco_data_dir() / "DISCON.IN").read_text()
    text = set_discon_value(text, "PRC_R_Torque", _PROBE_R_TORQUE)
    text = set_discon_value(text, "PRC_R_Pitch", _PROBE_R_PITCH)
    probe = DisconLibrary(text, dt_s=0.1, layout=bare)
    probe.close_log_level = logging.DEBUG
    try:
        sample = {
            "generator_speed_rad_s": 40.0,
            "rotor_speed_rad_s": 40.0 / dtu10mw.GEARBOX_RATIO,
            "pitch_rad": 0.0,
            "generator_torque_n_m": 1.0e5,
            "wind_speed_m_s": 9.0,
        }
        out = probe.call(STATUS_FIRST, 0.0, **sample)
        if out.fail < 0:
            raise RoscoError(f"the layout probe did not start: {out.message}")
        cntrpar, localvar = probe.read(bare.cntrpar), probe.read(bare.localvar)
        layout = dataclasses.replace(
            bare,
            cntrpar_r_torque=_unique_offset(cntrpar, _PROBE_R_TORQUE, "CntrPar%PRC_R_Torque"),
            cntrpar_r_pitch=_unique_offset(cntrpar, _PROBE_R_PITCH, "CntrPar%PRC_R_Pitch"),
            localvar_r_torque=_unique_offset(localvar, _PROBE_R_TORQUE, "LocalVar%PRC_R_Torque"),
            localvar_r_pitch=_unique_offset(localvar, _PROBE_R_PITCH, "LocalVar%PRC_R_Pitch"),
        )
        probe.layout = layout
        probe.set_rating(r_torque=_CHECK_R_TORQUE, r_pitch=_CHECK_R_PITCH)
        probe.call(STATUS_RUN, 0.1, **sample)
        if probe.rating_in_use() != (_CHECK_R_TORQUE, _CHECK_R_PITCH):
            raise RoscoError(
                f"a rating written into CntrPar is not the one ROSCO used ({probe.rating_in_use()})"
            )
    finally:
        probe.close()
    _LAYOUTS[source] = layout
    return layout


@dataclass(frozen=True)
class DisconOutputs:
    pitch_rad: float  # demanded collective pitch (avrSWAP(42))
    generator_torque_n_m: float  # demanded generator torque (avrSWAP(47))
    message: str  # ROSCO's avcMSG ('' when it has nothing to say)
    fail: int  # aviFAIL: 0 ok, 1 a warning, < 0 an error


class DisconLibrary:
    """One loaded copy of ``libdiscon.so`` in its own working directory.

    ``call`` is one DISCON call: it fills the avrSWAP array with the sample's measurements
    (indices as ``rosco.toolbox.control_interface.ControllerInterface.call_controller``), calls
    the library and returns its demands. ``close`` makes the final call (``iStatus = -1``),
    unloads the copy and removes the directory. ``set_rating`` writes ROSCO's two rating
    constants for the next call; ``state`` / ``set_state`` copy ROSCO's ``LocalVar`` and
    ``objInst`` out and back (``RoscoLayout``).
    """

    def __init__(
        self,
        discon_text: str,
        *,
        dt_s: float,
        work_dir: Path | None = None,
        layout: RoscoLayout | None = None,
    ):
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
        source = library_path()
        self._own_dir = work_dir is None
        self.work_dir = Path(tempfile.mkdtemp(prefix="rosco_")) if work_dir is None else work_dir
        self.work_dir.mkdir(parents=True, exist_ok=True)
        perf = rosco_data_dir() / "Cp_Ct_Cq.DTU10MW.txt"
        shutil.copy(perf, self.work_dir / perf.name)
        self._source = source
        self.discon_path = self.work_dir / "DISCON.IN"
        self.discon_path.write_text(discon_text)
        self.dt_s = float(dt_s)
        _load_runtime(source)
        self.layout = rosco_layout(source) if layout is None else layout
        self.loads = 0
        self._lib = self._load()
        self._base = ctypes.cast(self._lib.DISCON, ctypes.c_void_p).value - self.layout.discon
        self._avr = np.zeros(AVR_SIZE, dtype=np.float32)
        self._fail = ctypes.c_int32(0)
        self._infile = str(self.discon_path).encode()
        self._outname = str(self.work_dir / "rosco.RO").encode()
        self._msg = ctypes.create_string_buffer(MESSAGE_SIZE)
        self.calls = 0
        self.closed = False
        self.close_log_level = logging.INFO  # the layout probe's: DEBUG

    def _load(self):
        """A copy of the library of its own (its own Fortran state), under a name the dynamic
        loader has not opened (it hands back the loaded copy for a name it already has)."""
        self.loads += 1
        copy = self.work_dir / f"libdiscon_{self.loads}.so"
        shutil.copy(self._source, copy)
        lib = ctypes.CDLL(str(copy), mode=ctypes.RTLD_LOCAL)
        copy.unlink()  # the mapping stays; nothing is left behind if the process dies
        lib.DISCON.argtypes = [
            ctypes.POINTER(ctypes.c_float),
            ctypes.POINTER(ctypes.c_int32),
            ctypes.c_char_p,
            ctypes.c_char_p,
            ctypes.c_char_p,
        ]
        lib.DISCON.restype = None
        return lib

    @staticmethod
    def _unload(lib) -> None:
        handle = lib._handle
        libc = ctypes.CDLL(None)
        libc.dlclose.argtypes = [ctypes.c_void_p]
        libc.dlclose(handle)

    def read(self, variable: tuple[int, int]) -> bytes:
        """A copy of one of ROSCO's SAVE variables (``RoscoLayout``: address, size)."""
        self._require_open()
        address, size = variable
        return ctypes.string_at(self._base + address, size)

    def _double(self, variable: tuple[int, int], offset: int) -> ctypes.c_double:
        if not 0 <= offset <= variable[1] - 8:
            raise RoscoError("the rating's place in ROSCO's state is not known")
        return ctypes.c_double.from_address(self._base + variable[0] + offset)

    def set_rating(self, *, r_torque: float, r_pitch: float) -> None:
        """ROSCO's ``CntrPar%PRC_R_Torque`` and ``PRC_R_Pitch`` for the next call (``PRC_Comm =
        0``: ROSCO copies them into ``LocalVar%PRC_R_*`` at every call and acts on those)."""
        self._require_open()
        for name, value in (("r_torque", r_torque), ("r_pitch", r_pitch)):
            if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
                raise ValueError(f"{name} must be in [0, 1], got {value!r}")
        lay = self.layout
        self._double(lay.cntrpar, lay.cntrpar_r_torque).value = float(r_torque)
        self._double(lay.cntrpar, lay.cntrpar_r_pitch).value = float(r_pitch)

    def rating_in_use(self) -> tuple[float, float]:
        """``(LocalVar%PRC_R_Torque, LocalVar%PRC_R_Pitch)``: the rating ROSCO acted on at its
        last call."""
        self._require_open()
        lay = self.layout
        return (
            self._double(lay.localvar, lay.localvar_r_torque).value,
            self._double(lay.localvar, lay.localvar_r_pitch).value,
        )

    def state(self) -> bytes:
        """ROSCO's state between two calls: ``LocalVar`` and ``objInst``, the variables its own
        checkpoint (``iStatus = -8``) writes; ``CntrPar`` and ``PerfData`` are the files'."""
        return self.read(self.layout.localvar) + self.read(self.layout.objinst)

    def set_state(self, state: bytes) -> None:
        """Back to a ``state()`` of this copy (what ROSCO's restart, ``iStatus = -9``, reads)."""
        self._require_open()
        (local_at, local_size), (obj_at, obj_size) = self.layout.localvar, self.layout.objinst
        if not isinstance(state, bytes) or len(state) != local_size + obj_size:
            raise ValueError("not a state of this library's ROSCO")
        ctypes.memmove(self._base + local_at, state, local_size)
        ctypes.memmove(self._base + obj_at, state[local_size:], obj_size)

    def _require_open(self) -> None:
        if self.closed:
            raise RoscoError("ROSCO instance already shut down")

    def call(
        self,
        status: int,
        time_s: float,
        *,
        generator_speed_rad_s: float,
        rotor_speed_rad_s: float,
        pitch_rad: float,
        generator_torque_n_m: float,
        wind_speed_m_s: float,
        generator_efficiency: float = dtu10mw.GENERATOR_EFFICIENCY,
    ) -> DisconOutputs:
        self._require_open()
        a = self._avr
        a[0] = status
        a[1] = time_s
        a[2] = self.dt_s
        a[3] = a[32] = a[33] = pitch_rad
        a[13] = generator_speed_rad_s * generator_torque_n_m  # mechanical power at the generator
        a[14] = generator_speed_rad_s * generator_torque_n_m * generator_efficiency
        a[19] = generator_speed_rad_s
        a[20] = rotor_speed_rad_s
        a[22] = generator_torque_n_m
        a[23] = 0.0  # nacelle vane: no yaw misalignment
        a[26] = wind_speed_m_s
        a[27] = 0.0  # collective pitch
        a[36] = 0.0  # nacelle heading
        a[48] = CHAR_BUFFER
        a[49] = len(self._infile)
        a[50] = len(self._outname)
        a[51] = CHAR_BUFFER
        a[60] = 3  # blades
        self._fail.value = 0
        self._lib.DISCON(
            a.ctypes.data_as(ctypes.POINTER(ctypes.c_float)),
            ctypes.byref(self._fail),
            self._infile,
            self._outname,
            self._msg,
        )
        self.calls += 1
        message = self._msg.value.decode(errors="replace").strip()
        return DisconOutputs(
            pitch_rad=float(a[41]),
            generator_torque_n_m=float(a[46]),
            message=message,
            fail=int(self._fail.value),
        )

    def close(self, time_s: float = 0.0) -> None:
        """The final call (``iStatus = -1``), then unload the copy and remove the directory."""
        if self.closed:
            return
        try:
            if self.calls:
                self._avr[0] = STATUS_LAST
                self._avr[1] = time_s
                self._fail.value = 0
                self._lib.DISCON(
                    self._avr.ctypes.data_as(ctypes.POINTER(ctypes.c_float)),
                    ctypes.byref(self._fail),
                    self._infile,
                    self._outname,
                    self._msg,
                )
                logger.log(
                    self.close_log_level,
                    "ROSCO shut down: its final call (iStatus = -1) at t = %.1f s after %d calls",
                    time_s,
                    self.calls,
                )
        finally:
            self.closed = True
            self._unload(self._lib)
            del self._lib
            if self._own_dir:
                shutil.rmtree(self.work_dir, ignore_errors=True)


# --- from the farm's demand to ROSCO's rating ---


@dataclass(frozen=True)
class RoscoRating:
    """ROSCO's power ratings for a demand (docs/rosco.md, "From P_dem to R")."""

    r_pitch: float  # PRC_R_Pitch: fraction of the available power (below rated), [0, 1]
    r_torque: float  # PRC_R_Torque: fraction of the rated torque (above rated), [0, 1]
    saturated: bool  # the demand is at or above what the wind gives: ROSCO runs greedy
    p_dem_w: float  # the demand used, clipped to [0, rated]


def rating_from_demand(
    p_dem_w: float,
    p_available_w: float,
    rated_power_w: float = dtu10mw.RATED_POWER_W,
    step: float = RATING_STEP,
) -> RoscoRating:
    """``P_dem`` -> ROSCO's ratings, with the turbine's own available-power estimate.

    Below rated (``P_av < P_rated``) the rating acts through the fine pitch:
    ``R_pitch = P_dem / P_av`` and ``R_torque = 1``; at and above rated through the rated
    torque: ``R_torque = P_dem / P_rated`` and ``R_pitch = 1``. Both are clipped to [0, 1] and
    rounded down to ``step`` if it is > 0; ``saturated`` when ``P_dem >= P_av`` (R would
    exceed 1).
    Raises ValueError for a demand or estimate that is not a finite number.
    """
    for name, value in (("p_dem_w", p_dem_w), ("p_available_w", p_available_w)):
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{name} must be a finite number, got {value!r}")
    if not rated_power_w > 0.0:
        raise ValueError(f"rated_power_w must be > 0, got {rated_power_w!r}")
    p_dem = min(max(float(p_dem_w), 0.0), rated_power_w)
    p_av = min(max(float(p_available_w), 0.0), rated_power_w)
    saturated = p_dem >= p_av
    if p_av >= rated_power_w:
        r_pitch, r_torque = 1.0, p_dem / rated_power_w
    else:
        r_pitch, r_torque = (1.0 if saturated else p_dem / p_av), 1.0

    def quantise(r: float) -> float:
        r = math.floor(r / step + 1e-9) * step if step > 0.0 else r
        return min(max(r, 0.0), 1.0)

    return RoscoRating(
        r_pitch=quantise(r_pitch), r_torque=quantise(r_torque), saturated=saturated, p_dem_w=p_dem
    )


TSR_OPERATIONAL = 8.0  # tuning.yaml's TSR_operational (DISCON.IN VS_TSRopt)


@dataclass(frozen=True)
class RoscoParams:
    """What callers of a turbine controller read of its parameters."""

    rated_power_w: float


@dataclass(frozen=True)
class RoscoStatus:
    saturated: bool
    mode: str  # "tracking" | "saturated" | "fallback"
    r_pitch: float
    r_torque: float
    rating_changed: bool  # this sample carries a new rating
    available_power_w: float  # the estimate R was computed from
    p_dem_w: float
    message: str  # ROSCO's message of the sample, '' if none
    fallback: bool  # ROSCO failed; the commands hold the last good ones
    # the speed ROSCO's torque loop tracks below rated, TSR_opt V / R capped at rated, at our
    # wind estimate (ROSCO's own estimate stays inside the library)
    rotor_speed_reference_rad_s: float


class RoscoController:
    """A turbine controller running ROSCO; ``step`` once per sample with an explicit ``dt_s``.

    The same sample order as the study's controller (``PowerTrackingController``): the
    measurements of sample k in, the commands for the rotor's step out. The caller gives the
    available-power estimate (the turbine's own: ``WindSpeedEstimator``) and the wind it
    estimated (ROSCO's avrSWAP(27), the hub wind it initialises its own estimator from).

    A new rating reaches ROSCO at the sample it is asked for (``DisconLibrary.set_rating``);
    ``rating_step`` > 0 rounds it down and ``rating_period_s`` > 0 holds it between changes
    (both 0 by default). ``snapshot`` / ``restore`` copy ROSCO's state out and back, for a tick
    the caller steps again with a late demand.

    A failure of the library (``aviFAIL < 0``) does not raise from ``step``: the controller
    keeps the last good commands, sets ``fallback`` and the message in its status (the agent
    logs it and falls back), and ``failed`` stays set; ``RoscoError`` is raised only when the
    library cannot start.
    """

    def __init__(
        self,
        *,
        dt_s: float,
        initial: TurbineMeasurements,
        initial_generator_torque_n_m: float,
        initial_wind_speed_m_s: float,
        discon_text: str | None = None,
        work_dir: Path | None = None,
        gearbox_ratio: float = dtu10mw.GEARBOX_RATIO,
        rated_power_w: float = dtu10mw.RATED_POWER_W,
        rating_period_s: float = RATING_PERIOD_S,
        rating_step: float = RATING_STEP,
    ) -> None:
        if not (math.isfinite(rating_period_s) and rating_period_s >= 0.0):
            raise ValueError(f"rating_period_s must be >= 0, got {rating_period_s!r}")
        if not (math.isfinite(rating_step) and 0.0 <= rating_step < 1.0):
            raise ValueError(f"rating_step must be in [0, 1), got {rating_step!r}")
        self.rating_period_s = float(rating_period_s)
        self.rating_step = float(rating_step)
        self._rating_since_s = -math.inf
        self.base_text = (
            discon_text if discon_text is not None else (rosco_data_dir() / "DISCON.IN").read_text()
        )
        self.gearbox_ratio = gearbox_ratio
        self.rated_power_w = rated_power_w
        self.dt_s = float(dt_s)
        self.rating = RoscoRating(1.0, 1.0, True, rated_power_w)
        self.library = DisconLibrary(self._text(self.rating), dt_s=dt_s, work_dir=work_dir)
        self.params = RoscoParams(rated_power_w=rated_power_w)
        self.time_s = 0.0
        self.failed = False
        self.saturated = False
        self.rating_changes = 0
        self._wind_m_s = float(initial_wind_speed_m_s)
        self._last = TurbineCommands(
            pitch_deg=initial.pitch_deg, generator_torque_n_m=initial_generator_torque_n_m
        )
        out = self._call(
            STATUS_FIRST, initial, initial_generator_torque_n_m, initial_wind_speed_m_s
        )
        if out.fail < 0:
            message = out.message
            self.close()
            raise RoscoError(f"ROSCO did not start: {message}")

    def rotor_speed_reference_rad_s(self, p_dem_w: float = 0.0) -> float:
        """TSR_opt V / R, capped at the rated rotor speed, at the latest wind estimate."""
        del p_dem_w  # ROSCO's speed set-point does not depend on the demand below rated
        rated = dtu10mw.RATED_GENERATOR_SPEED_RPM * dtu10mw.RPM_TO_RAD_S / self.gearbox_ratio
        return min(TSR_OPERATIONAL * self._wind_m_s / dtu10mw.ROTOR_RADIUS_M, rated)

    def snapshot(self) -> tuple:
        """The state before the next step, for ``restore``: ours and ROSCO's (its ``LocalVar``
        and ``objInst``, what its own checkpoint writes)."""
        return (
            self.time_s,
            self.rating,
            self._last,
            self.failed,
            self.saturated,
            self._wind_m_s,
            self._rating_since_s,
            None if self.library.closed else self.library.state(),
        )

    def restore(self, state: tuple) -> None:
        """Back to a ``snapshot``: the next step redoes the snapshot's step."""
        (
            self.time_s,
            self.rating,
            self._last,
            self.failed,
            self.saturated,
            self._wind_m_s,
            self._rating_since_s,
            rosco_state,
        ) = state
        if rosco_state is not None:
            self.library.set_state(rosco_state)
            self._set_rating(self.rating)

    def _text(self, rating: RoscoRating) -> str:
        text = set_discon_value(self.base_text, "PRC_R_Pitch", min(rating.r_pitch, R_PITCH_GREEDY))
        return set_discon_value(text, "PRC_R_Torque", rating.r_torque)

    def _set_rating(self, rating: RoscoRating) -> None:
        self.library.set_rating(
            r_torque=rating.r_torque, r_pitch=min(rating.r_pitch, R_PITCH_GREEDY)
        )

    def _call(self, status, m: TurbineMeasurements, torque, wind) -> DisconOutputs:
        return self.library.call(
            status,
            self.time_s,
            generator_speed_rad_s=m.generator_speed_rad_s,
            rotor_speed_rad_s=m.generator_speed_rad_s / self.gearbox_ratio,
            pitch_rad=math.radians(m.pitch_deg),
            generator_torque_n_m=torque,
            wind_speed_m_s=wind,
        )

    def step(
        self,
        measurements: TurbineMeasurements,
        p_dem_w: float,
        dt_s: float,
        *,
        generator_torque_n_m: float,
        p_available_w: float,
        wind_speed_m_s: float,
    ) -> tuple[TurbineCommands, RoscoStatus]:
        if not math.isclose(dt_s, self.dt_s, rel_tol=1e-9):
            raise ValueError(f"ROSCO was set up for dt_s = {self.dt_s}, got {dt_s!r}")
        asked = rating_from_demand(
            p_dem_w, p_available_w, self.rated_power_w, step=self.rating_step
        )
        self._wind_m_s = float(wind_speed_m_s)
        self.time_s += dt_s
        self.saturated = asked.saturated
        if self.failed:
            return self._last, self._status(asked, p_available_w, False, "", True)
        due = self.time_s - self._rating_since_s >= self.rating_period_s - 1e-9
        changed = due and (asked.r_pitch, asked.r_torque) != (
            self.rating.r_pitch,
            self.rating.r_torque,
        )
        if changed:
            self._set_rating(asked)
            self.rating = asked
            self._rating_since_s = self.time_s
            self.rating_changes += 1
        elif due:  # the demand behind an unchanged rating: the status says what is asked
            self.rating = asked
        rating = self.rating
        out = self._call(STATUS_RUN, measurements, generator_torque_n_m, wind_speed_m_s)
        if out.fail < 0:
            self.failed = True
            return self._last, self._status(
                rating, p_available_w, changed, out.message, True, asked
            )
        self._last = TurbineCommands(
            pitch_deg=math.degrees(out.pitch_rad), generator_torque_n_m=out.generator_torque_n_m
        )
        return self._last, self._status(rating, p_available_w, changed, out.message, False, asked)

    def _status(self, rating, p_av, changed, message, fallback, asked=None) -> RoscoStatus:
        """``rating``: the one in force; ``asked``: this sample's demand's (the saturation)."""
        saturated = (asked or rating).saturated
        return RoscoStatus(
            saturated=saturated,
            mode="fallback" if fallback else ("saturated" if saturated else "tracking"),
            r_pitch=rating.r_pitch,
            r_torque=rating.r_torque,
            rating_changed=changed,
            available_power_w=float(p_av),
            p_dem_w=rating.p_dem_w,
            message=message,
            fallback=fallback,
            rotor_speed_reference_rad_s=self.rotor_speed_reference_rad_s(rating.p_dem_w),
        )

    def close(self) -> None:
        """ROSCO's final call, the library unloaded, its directory removed."""
        self.library.close(self.time_s)

    def __enter__(self) -> RoscoController:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
