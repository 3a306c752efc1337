/* The wires' Dahl hysteresis as a C callback for mjcb_passive: the same force as
 * twin.plant.wire.wire_hysteresis (the Python reference), operation for operation, compiled at first use by
 * twin.plant.wire.compiled_wire_hysteresis() with -ffp-contract=off (no fused multiply-adds) and checked bit
 * for bit against it by the tests.
 *
 * MuJoCo calls mjcb_passive once per mj_step (and per mj_forward), after the tendon lengths and body positions
 * of the step's qpos, to add forces to qfrc_passive. This one acts only on a model with the numeric
 * "wire_dahl" whose saturation force is positive:
 *   numeric "wire_dahl" (constants of the model, written by twin.plant.model.build_model):
 *     [tendon, body, saturation force F_s (N), transition length x_c (m)]
 *   mjData.userdata[4], [5], [6] (per-data state after the coil current's four, twin.plant.wire.STATE_*):
 *     [the Dahl force F (N), the tendon length x (m) it was last updated at, update at this call (0 or 1)]
 * When the update flag is set (StageHardware sets it before each sample's mj_step) the state moves over the
 * monotone move dx = x - x_last since the last update, F <- s F_s + (F - s F_s) exp(-|dx| / x_c), s = sign(dx)
 * (exact for Dahl's model with exponent 1), and the flag is cleared: F is the sample start's, held over the
 * sample's steps, as the wires' force was when Python applied it once per sample. At every call the head
 * feels -F along x at its centre of mass, applied as xfrc_applied would be (mj_applyFT); mj_forward without
 * the flag does not disturb the state; a reset data (userdata zeroed) starts again from F = 0 at x = 0.
 * A "wire_dahl" numeric of the wrong shape or indices, or too few userdata values, is refused with mju_error
 * (the Python bindings raise mujoco.FatalError).
 */
#include <math.h>
#include <string.h>
#include <mujoco/mujoco.h>

/* the layout of mjData.userdata (twin.plant.wire.STATE_FORCE, STATE_POSITION) */
#define FORCE 4
#define POSITION 5
#define UPDATE 6
#define STATE_END 7

void twin_wire_hysteresis(const mjModel* m, mjData* d) {
  int k = 0;
  while (k < m->nnumeric && strcmp(m->names + m->name_numericadr[k], "wire_dahl")) k++;
  if (k == m->nnumeric) return;  /* not a model of the stage twin */
  const mjtNum* w = m->numeric_data + m->numeric_adr[k];
  int size = m->numeric_size[k];
  if (size != 4 || m->nuserdata < STATE_END) {
    mju_error("twin_wire_hysteresis: numeric 'wire_dahl' has %d values and the model %d userdata values; "
              "expected 4 and at least %d", size, (int)m->nuserdata, STATE_END);
    return;
  }
  double saturation = w[2], length = w[3];
  if (saturation <= 0.0) return;  /* no hysteresis */
  int tendon = (int)w[0], body = (int)w[1];
  if (tendon < 0 || tendon >= m->ntendon || body < 1 || body >= m->nbody || !(length > 0.0)) {
    mju_error("twin_wire_hysteresis: numeric 'wire_dahl' names tendon %d, body %d, length %g; expected a "
              "tendon of the model's %d, a body of its %d and a positive length", tendon, body, length,
              (int)m->ntendon, (int)m->nbody);
    return;
  }
  mjtNum* state = d->userdata;
  if (state[UPDATE] != 0.0) {
    double x = d->ten_length[tendon];
    double dx = x - state[POSITION];
    state[POSITION] = x;
    state[UPDATE] = 0.0;
    if (dx != 0.0) {
      double target = copysign(saturation, dx);
      state[FORCE] = target + (state[FORCE] - target) * exp(-fabs(dx) / length);
    }
  }
  mjtNum force[3] = {-state[FORCE], 0.0, 0.0};
  mjtNum torque[3] = {0.0, 0.0, 0.0};
  mj_applyFT(m, d, force, torque, d->xipos + 3 * body, body, d->qfrc_passive);
}
