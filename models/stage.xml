<!--
  Lorentz-force (voice-coil) nanopositioning stage: +-5 mm stroke along x on three flexure guides.
  Specification: Goteea, Zhang, Dong, "Electronically enhancing the long-range nanopositioning accuracy of a
  Lorentz force actuator"; design decisions in docs/design.md. SI units.

  Mechanics: the real stage (the plant's truth); the controller holds the identified m = 0.085 kg,
  c = 9.243 N s/m, k = 1691 N/m (Sec. 4.1) instead (docs/design.md, D11). Derived by twin/plant/mechanics.py
  (`python -m twin.plant.mechanics` prints these numbers) from the calibrated parameter set:
    ground --k_outer-- flexure_stage (m_i) --k_inner-- head (m_h), fixed tendon head_x = q_outer + q_inner
    is the head's absolute position relative to the stator.
    m_h = 0.089 kg (actual, Sec. 4.1); flexures k = 1652.5 N/m (measured, Sec. 2.5 / 4.1), alpha = 0.5:
    k_outer = k_inner = k/(alpha(1-alpha)) = 3305 N/m; the wires add 38.5 N/m head-to-ground (calibrated:
    stiffness on tendon head_x); det(K - (2 pi 117.47)^2 M) = 0 (FEA second mode) => m_i = 0.0125777 kg.
    Air damping between bobbin and center pole (Sec. 2.5) acts head-to-ground: damping on tendon head_x.
    Flexure material damping, zeta = 1 % (assumed), stiffness-proportional: c_j = 2 zeta / (2 pi 117.47) * k_j
    = 0.089556 N s/m per axial joint; it adds 0.0448 N s/m at low frequency, taken off the air damper:
    9.243 (calibrated) - 0.0448 = 9.19822 N s/m on head_x. Rotational joints: c = 2 zeta I w.
    Parasitic modes: torsion about x (122.14 Hz), tilts about y and z (203.5 Hz): stiffness = I (2 pi f)^2
    with assumed head inertias Ix = 1.6e-5, Iyz = 1.1e-5 kg m^2.

  Actuator `coil`: ctrl = coil current (A, +-4 A TA115 limit, Sec. 3.3); force = Kf(x, sign i) * i through
  gaintype="user" (mjcb_act_gain, installed by twin.plant.actuator). The drive's 5 kHz lag (tau = 31.83 us) is
  electronics and lives with them (twin.hardware.electronics.DriveLag): it integrates the coil current exactly
  and hands each physics step the current that step must apply, so that MuJoCo's step adds no delay of its own
  (set inside mj_step by mjcb_control, twin.plant.coil_current, from the numeric `drive_lag` and the userdata
  that the model builder adds). The gain callback reads the numeric whose index is the actuator's gainprm[0]
  (0: `kf_table`):
    [n, gap_widening_per_A, x_1..x_n, push_1..push_n, pull_1..pull_n]
  This file carries a flat 13.5 N/A placeholder (Sec. 3.2 average); the twin replaces it with
  assets/force_constant.csv when it loads the model. Without the callback MuJoCo's user gain is 0.
  The force acts between ground and head through the tendon, not on a relative joint.
-->
<mujoco model="lorentz_stage">
  <compiler angle="radian" meshdir="../assets/meshes" autolimits="true"/>
  <option timestep="1e-4" integrator="implicitfast" gravity="0 0 -9.81"/>

  <default>
    <default class="visual">
      <geom type="mesh" contype="0" conaffinity="0" group="2" density="0"/>
    </default>
    <default class="flexure_axial">
      <joint type="slide" axis="1 0 0" damping="0"/>
    </default>
    <default class="flexure_rotation">
      <joint type="hinge" damping="0"/>
    </default>
  </default>

  <custom>
    <numeric name="kf_table" data="2 0  -0.006 0.006  13.5 13.5  13.5 13.5"/>
  </custom>

  <asset>
    <material name="steel" rgba="0.35 0.36 0.38 1"/>
    <material name="magnet" rgba="0.55 0.1 0.1 1"/>
    <material name="copper" rgba="0.78 0.45 0.2 1"/>
    <material name="aluminium" rgba="0.75 0.77 0.8 1"/>
    <material name="flexure" rgba="0.5 0.65 0.85 1"/>
    <material name="scale" rgba="0.2 0.2 0.25 1"/>
    <mesh name="back_plate" file="back_plate.stl"/>
    <mesh name="motor_case" file="motor_case.stl"/>
    <mesh name="center_pole" file="center_pole.stl"/>
    <mesh name="encoder_reader" file="encoder_reader.stl"/>
    <mesh name="flexure_holder" file="flexure_holder.stl"/>
    <mesh name="magnet_1" file="magnet_1.stl"/>
    <mesh name="magnet_2" file="magnet_2.stl"/>
    <mesh name="magnet_3" file="magnet_3.stl"/>
    <mesh name="magnet_4" file="magnet_4.stl"/>
    <mesh name="magnet_5" file="magnet_5.stl"/>
    <mesh name="magnet_6" file="magnet_6.stl"/>
    <mesh name="coil" file="coil.stl"/>
    <mesh name="bobbin" file="bobbin.stl"/>
    <mesh name="head" file="head.stl"/>
    <mesh name="encoder_ruler" file="encoder_ruler.stl"/>
    <mesh name="ruler_holder" file="ruler_holder.stl"/>
    <mesh name="flexure_1" file="flexure_1.stl"/>
    <mesh name="flexure_2" file="flexure_2.stl"/>
    <mesh name="flexure_3" file="flexure_3.stl"/>
  </asset>

  <worldbody>
    <light name="key" pos="0.1 -0.15 0.2" dir="-0.4 0.6 -0.7" directional="true"/>
    <body name="stator">
      <geom name="back_plate" class="visual" mesh="back_plate" material="steel"/>
      <geom name="motor_case" class="visual" mesh="motor_case" material="steel"/>
      <geom name="center_pole" class="visual" mesh="center_pole" material="steel"/>
      <geom name="magnet_1" class="visual" mesh="magnet_1" material="magnet"/>
      <geom name="magnet_2" class="visual" mesh="magnet_2" material="magnet"/>
      <geom name="magnet_3" class="visual" mesh="magnet_3" material="magnet"/>
      <geom name="magnet_4" class="visual" mesh="magnet_4" material="magnet"/>
      <geom name="magnet_5" class="visual" mesh="magnet_5" material="magnet"/>
      <geom name="magnet_6" class="visual" mesh="magnet_6" material="magnet"/>
      <geom name="flexure_holder" class="visual" mesh="flexure_holder" material="aluminium"/>
      <geom name="encoder_reader" class="visual" mesh="encoder_reader" material="scale"/>
    </body>
    <body name="flexure_stage">
      <joint name="flexure_outer" class="flexure_axial" stiffness="3305" damping="0.089556"/>
      <inertial pos="0.0055 0 0" mass="0.0125777" diaginertia="2e-6 1e-6 1e-6"/>
      <geom name="flexure_1" class="visual" mesh="flexure_1" material="flexure"/>
      <geom name="flexure_2" class="visual" mesh="flexure_2" material="flexure"/>
      <geom name="flexure_3" class="visual" mesh="flexure_3" material="flexure"/>
      <body name="head">
        <joint name="flexure_inner" class="flexure_axial" stiffness="3305" damping="0.089556"/>
        <!-- torsion 122.14 Hz: 1.6e-5 * (2 pi 122.14)^2 ; tilts 203.5 Hz: 1.1e-5 * (2 pi 203.5)^2 -->
        <joint name="head_torsion" class="flexure_rotation" axis="1 0 0" stiffness="9.42314" damping="0.000245577"/>
        <joint name="head_tilt_y" class="flexure_rotation" axis="0 1 0" stiffness="17.9838" damping="0.000281298"/>
        <joint name="head_tilt_z" class="flexure_rotation" axis="0 0 1" stiffness="17.9838" damping="0.000281298"/>
        <inertial pos="0 0 0" mass="0.089" diaginertia="1.6e-5 1.1e-5 1.1e-5"/>
        <geom name="coil" class="visual" mesh="coil" material="copper"/>
        <geom name="bobbin" class="visual" mesh="bobbin" material="aluminium"/>
        <geom name="head" class="visual" mesh="head" material="aluminium"/>
        <geom name="ruler_holder" class="visual" mesh="ruler_holder" material="aluminium"/>
        <geom name="encoder_ruler" class="visual" mesh="encoder_ruler" material="scale"/>
        <site name="encoder_scale" pos="0.005 0.0245 0" size="0.001"/>
        <site name="coil_center" pos="-0.023 0 0" size="0.001"/>
      </body>
    </body>
  </worldbody>

  <tendon>
    <fixed name="head_x" damping="9.19822" stiffness="38.5">
      <joint joint="flexure_outer" coef="1"/>
      <joint joint="flexure_inner" coef="1"/>
    </fixed>
  </tendon>

  <actuator>
    <general name="coil" tendon="head_x" gaintype="user" gainprm="0" biastype="none" ctrlrange="-4 4"/>
  </actuator>

  <sensor>
    <tendonpos name="head_position" tendon="head_x"/>
    <tendonvel name="head_velocity" tendon="head_x"/>
    <actuatorfrc name="lorentz_force" actuator="coil"/>
  </sensor>

  <keyframe>
    <key name="home" qpos="0 0 0 0 0" ctrl="0"/>
  </keyframe>
</mujoco>
