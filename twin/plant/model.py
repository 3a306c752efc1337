"""The MJCF model of the stage: load ``models/stage.xml``, apply the parameters through ``mujoco.MjSpec``,
and read it back (modal frequencies, low-frequency m, c, k) from the compiled model.

``build_model(params, table)`` sets the masses and stiffnesses of ``twin.plant.mechanics.derive_chain``, the
current limit, the physics timestep and the force-constant table (numeric ``kf_table``), reserves the numeric
``drive_lag`` and the userdata the coil-current and wire callbacks read (``twin.plant.coil_current``,
``twin.plant.wire``), then compiles the physical model, with the meshes, as any MuJoCo tool shows it, and
writes the wires' hysteresis into its numeric ``wire_dahl``; the file is parsed once per version into a template
that each build copies (``_parsed_spec``). ``build_stepping_model`` compiles the model a
run steps: the same dynamics without the 19 visual meshes and with contact and constraint off (nothing in
this model can touch), and with the air damper's half-step of ``implicitfast`` taken out of the head's mass:

  MuJoCo's implicit damping applies c v_{n+1} = c (x_{n+1} - x_n) / h, so the scheme solves
  m D2 x + c (x_{n+1} - x_n) / h + k x_n = F_n  (D2: the central second difference), which is, term for
  term, the central-difference discretization of (m + c h / 2) x'' + c x' + k x = F. A head lighter by
  c h / 2 (0.46 g of 81.8 g at 1e-4 s) makes the step second-order accurate; the flexures' own dampers
  (1 % of critical) leave a 0.04 % error and are not corrected.

``StagePhysics`` is a thin wrapper with named read-outs (head position, velocity, coil current, Lorentz
force, encoder-scale position) instead of raw indices, and MuJoCo's warnings read in one place
(``invalid_state``).
"""
from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from controllers.errors import ConfigError
from controllers.force_constant import ForceConstantTable
from controllers.force_constant import table_vector
from twin.plant import coil_current, wire
from twin.plant.actuator import TABLE_NAME
from twin.plant.mechanics import derive_chain
from twin import resources
from twin.params import TwinParams


def _mujoco_warning(message: str) -> None:
    """MuJoCo's warnings, kept from its default handler, which appends them to ./MUJOCO_LOG.TXT and prints them
    on stdout (where JSON or a recording may go); runs read the warnings from ``mjData.warning`` instead."""
    logging.getLogger("twin.mujoco").debug("MuJoCo: %s", message)


mujoco.set_mju_user_warning(_mujoco_warning)


def physics_steps_per_sample(sample_time_s: float, timestep_s: float) -> int:
    """MuJoCo steps per controller sample; the physics step must divide the controller period."""
    steps = int(round(sample_time_s / timestep_s))
    if steps < 1 or abs(steps * timestep_s - sample_time_s) > 1e-12:
        raise ConfigError(f"mechanics.physics_timestep_s ({timestep_s:g} s) must divide the controller "
                          f"period {sample_time_s:g} s")
    return steps


def build_stepping_model(params: TwinParams, table: ForceConstantTable, *, path: Path | None = None
                         ) -> mujoco.MjModel:
    """The lean, damper-compensated model that runs are stepped on (module docstring)."""
    return build_model(params, table, path=path, visual=False, damper_compensated=True)


def build_model(params: TwinParams, table: ForceConstantTable, *, path: Path | None = None, visual: bool = True,
                damper_compensated: bool = False) -> mujoco.MjModel:
    """Compile ``models/stage.xml`` (or ``path``) with ``params`` and the plant's (true) force-constant ``table``.

    The defaults give the physical model; ``visual=False`` drops the meshes (and contact, constraint),
    ``damper_compensated=True`` takes the damper's half-step out of the head's mass (module docstring).
    """
    path = path if path is not None else resources.model_path()
    if not path.is_file():
        raise ConfigError(f"model file not found: {path}")
    stat = path.stat()
    spec = _parsed_spec(str(path.resolve()), stat.st_mtime_ns, stat.st_size, visual).copy()
    mech = params.mechanics
    chain = derive_chain(mech)
    spec.option.timestep = mech.physics_timestep_s
    outer, head = spec.body("flexure_stage"), spec.body("head")
    outer.mass = chain.intermediate_mass_kg
    head.mass = chain.head_mass_kg
    head.inertia = [chain.head_inertia_x_kg_m2, chain.head_inertia_yz_kg_m2, chain.head_inertia_yz_kg_m2]
    for name, k, c in (
            ("flexure_outer", chain.outer_stiffness_N_per_m, chain.outer_damping_N_s_per_m),
            ("flexure_inner", chain.inner_stiffness_N_per_m, chain.inner_damping_N_s_per_m),
            ("head_torsion", chain.torsion_stiffness_N_m_per_rad, chain.torsion_damping_N_m_s),
            ("head_tilt_y", chain.tilt_y_stiffness_N_m_per_rad, chain.tilt_damping_N_m_s),
            ("head_tilt_z", chain.tilt_z_stiffness_N_m_per_rad, chain.tilt_damping_N_m_s)):
        joint = spec.joint(name)
        joint.stiffness[0] = k
        joint.damping[0] = c
    tendon = spec.tendon("head_x")
    tendon.damping[0] = chain.damping_N_s_per_m
    tendon.stiffness[0] = chain.wire_stiffness_N_per_m  # a spring to ground at the home length 0
    if damper_compensated:
        head.mass = chain.head_mass_kg - chain.damping_N_s_per_m * mech.physics_timestep_s / 2.0
    coil = spec.actuator("coil")
    coil.gainprm[0] = next(i for i, n in enumerate(spec.numerics) if n.name == TABLE_NAME)  # read by the callback
    coil.gainprm[1] = params.coil.asymmetry_knee_A
    coil.ctrlrange = [-params.drive.current_limit_A, params.drive.current_limit_A]
    numeric = spec.numeric(TABLE_NAME)
    data = table_vector(table.position_m, table.push_N_per_A, table.pull_N_per_A, params.coil.gap_widening_per_A)
    numeric.size = len(data)
    numeric.data = data
    # room for the drive lag's weights and each sample's state, read by coil_current.c (filled by StageHardware)
    substeps = physics_steps_per_sample(params.control.sample_time_s, mech.physics_timestep_s)
    spec.add_numeric(name=coil_current.NUMERIC_NAME, size=coil_current.numeric_size(substeps))
    spec.add_numeric(name=wire.NUMERIC_NAME, size=wire.NUMERIC_SIZE)  # filled below, once the indices exist
    spec.nuserdata = wire.STATE_END  # the coil current's sample, then the wires' Dahl state
    try:
        model = spec.compile()
    except ValueError as exc:
        reason = "; ".join(line.strip() for line in str(exc).splitlines() if line.strip())  # the error: one line
        raise ConfigError(f"{path}: MuJoCo could not compile the model: {reason}") from None
    wire.wire_numeric(model)[:] = [model.actuator_trnid[model.actuator("coil").id, 0], model.body("head").id,
                                   mech.wire_hysteresis_N, mech.wire_hysteresis_length_m]
    return model


@functools.lru_cache(maxsize=8)
def _parsed_spec(path: str, mtime_ns: int, size: int, visual: bool) -> mujoco.MjSpec:
    """The model file parsed, without its meshes (and contact, constraint) unless ``visual``: one template per
    file version (its modification time and size are in the key), which each build copies. Parsing and the
    meshes' removal took 3 of a lean build's 4 ms, and a Monte Carlo study builds a model for every drawn stage."""
    spec = mujoco.MjSpec.from_file(path)
    if not visual:
        for geom in [g for g in spec.geoms if g.type == mujoco.mjtGeom.mjGEOM_MESH]:
            spec.delete(geom)
        for mesh in list(spec.meshes):
            spec.delete(mesh)
        spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    return spec


def tendon_jacobian(model: mujoco.MjModel, tendon: int = 0) -> np.ndarray:
    """d(length)/d(qvel) of a fixed tendon, shape (nv,)."""
    jac = np.zeros(model.nv)
    adr, num = model.tendon_adr[tendon], model.tendon_num[tendon]
    for w in range(adr, adr + num):
        if model.wrap_type[w] != mujoco.mjtWrap.mjWRAP_JOINT:
            raise ConfigError("tendon_jacobian handles fixed (joint) tendons only")
        jac[model.jnt_dofadr[model.wrap_objid[w]]] += model.wrap_prm[w]
    return jac


def _matrices(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mass, stiffness and damping matrices (nv x nv) at the home configuration, tendon springs and dampers in."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    mass = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, mass)
    stiff = np.zeros(model.nv)
    stiff[model.jnt_dofadr] = model.jnt_stiffness
    damp = np.diag(model.dof_damping.copy())
    stiff = np.diag(stiff)
    for t in range(model.ntendon):
        j = tendon_jacobian(model, t)
        damp += model.tendon_damping[t] * np.outer(j, j)
        stiff += model.tendon_stiffness[t] * np.outer(j, j)
    return mass, stiff, damp


def modal_frequencies_hz(model: mujoco.MjModel) -> np.ndarray:
    """Undamped natural frequencies (Hz), ascending: eigenvalues of K v = w^2 M v of the compiled model."""
    mass, stiff, _ = _matrices(model)
    chol_inv = np.linalg.inv(np.linalg.cholesky(mass))  # K v = w^2 M v  <=>  (L^-1 K L^-T) u = w^2 u
    eig = np.linalg.eigvalsh(chol_inv @ stiff @ chol_inv.T)
    return np.sqrt(np.abs(np.sort(eig))) / (2.0 * math.pi)


@dataclass(frozen=True)
class LowFrequencyPlant:
    """The compiled model seen from the coil at low frequency: F = m x'' + c x' + k x."""

    mass_kg: float
    damping_N_s_per_m: float
    stiffness_N_per_m: float


def low_frequency_plant(model: mujoco.MjModel) -> LowFrequencyPlant:
    """m, c, k of the force-to-head-position compliance J (K + s C + s^2 M)^-1 J^T expanded in s."""
    mass, stiff, damp = _matrices(model)
    j = tendon_jacobian(model, model.actuator_trnid[0, 0])
    kinv_j = np.linalg.solve(stiff, j)
    g0 = j @ kinv_j
    return LowFrequencyPlant(float(kinv_j @ mass @ kinv_j / g0 ** 2), float(kinv_j @ damp @ kinv_j / g0 ** 2),
                             float(1.0 / g0))


class StagePhysics:
    """Named read-outs of one MuJoCo model and data of the stage (SI units)."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.actuator = model.actuator("coil").id
        self.tendon = model.actuator_trnid[self.actuator, 0]
        self.encoder_site = model.site("encoder_scale").id
        self.head_body = model.body("head").id
        self._intermediate_qpos = model.jnt_qposadr[model.joint("flexure_outer").id]
        jac = tendon_jacobian(model, self.tendon)
        # (dof, coefficient) of the tendon's slide joints, whose qpos and qvel share the index (electronics.c
        # reads the head's position and velocity from them too)
        self.terms = [(int(i), float(jac[i])) for i in np.flatnonzero(jac)]
        # views into the MjData buffers, fixed for its lifetime: each attribute access would build a new one;
        # the read-outs below index memoryviews of them, a third of the cost of ndarray.item per value
        d = self.data
        self._qpos, self._qvel, self._force = memoryview(d.qpos), memoryview(d.qvel), memoryview(d.actuator_force)
        self._site_x = memoryview(d.site_xpos[:, 0])  # the sites' x, strided
        self.ctrl, self.xfrc_applied = d.ctrl, d.xfrc_applied
        self._ctrl = memoryview(d.ctrl)
        self.reset()

    def reset(self) -> None:
        mujoco.mj_resetDataKeyframe(self.model, self.data, self.model.key("home").id)
        mujoco.mj_forward(self.model, self.data)
        self.encoder_home_m = float(self.data.site_xpos[self.encoder_site, 0])

    @property
    def head_position_m(self) -> float:
        """Head position along x relative to the stator: tendon head_x = q_outer + q_inner, from qpos.

        Read from qpos, not ``ten_length``: after ``mj_step`` the derived quantities are one step old.
        """
        return self._along_tendon(self._qpos)

    @property
    def head_velocity_m_per_s(self) -> float:
        return self._along_tendon(self._qvel)

    def _along_tendon(self, values: memoryview) -> float:
        """The tendon's coefficients applied to joint values (qpos or qvel)."""
        total = 0.0
        for i, c in self.terms:
            total += c * values[i]
        return total

    @property
    def intermediate_position_m(self) -> float:
        """Position of the flexures' intermediate stage (its slide joint), for drawing."""
        return self._qpos[self._intermediate_qpos]

    def sync(self) -> None:
        """Recompute body and site positions for the present qpos after stepping (the encoder reads a site)."""
        mujoco.mj_kinematics(self.model, self.data)

    @property
    def scale_position_m(self) -> float:
        """Where the encoder reads the ruler: the scale site's x, includes the head's tilt (Abbe error)."""
        return self._site_x[self.encoder_site] - self.encoder_home_m

    @property
    def coil_current_A(self) -> float:
        """The current the last physics step applied (the actuator's control)."""
        return self._ctrl[self.actuator]

    @property
    def lorentz_force_N(self) -> float:
        return self._force[self.actuator]

    def invalid_state(self) -> str | None:
        """The MuJoCo warnings raised so far (NaN or huge accelerations, a bad inertia, ...), as the reason the
        state is no longer physics, or None. The one place that reads ``mjData.warning``, as dm_control's
        ``Physics.check_invalid_state``; the loop decides what a warning ends."""
        # the struct array's number field at once: iterating the structs costs ~100 us per call
        names = [mujoco.mjtWarning(int(i)).name for i in np.flatnonzero(self.data.warning.number)]
        return f"MuJoCo warning {names}" if names else None
