/* The drive lag's coil current of each physics step as a C callback for mjcb_control: the same currents as
 * twin.hardware.electronics.DriveLag.step_currents (the Python reference), from the weights DriveLag
 * computed, with its two formulas written operation for operation; compiled at first use by
 * twin.plant.coil_current.compiled_coil_current() with -ffp-contract=off (no fused multiply-adds), so the
 * currents are the same doubles, which the tests check bit for bit.
 *
 * MuJoCo calls mjcb_control once per mj_step, before the actuators' forces. This one acts only on a model
 * with the numeric "drive_lag" and only while its data's userdata holds a sample in progress:
 *   numeric "drive_lag" (constants of the run, written once):
 *     [actuator, substeps, settled_after, left, right, decay_1 .. decay_{substeps-1}]
 *   mjData.userdata (the sample, written before each mj_step(m, d, substeps)):
 *     [steps left, command u, current i at the sample's start, previous command]
 * Step n = substeps - (steps left) of the sample gets
 *   n = 0:                  0.5 (previous + u) + (i - previous) left + (i - u) right
 *   0 < n < settled_after:  u + (i - u) decay_n
 *   otherwise:              u
 * and counts the steps left down by one. At 0 steps left (the sample done, or a reset data: resets zero
 * userdata) it leaves ctrl alone, so mj_forward and other models are untouched by the process-wide callback.
 * A "drive_lag" numeric of the wrong shape, or a model without the userdata, is refused with mju_error (the
 * Python bindings raise mujoco.FatalError).
 */
#include <string.h>
#include <mujoco/mujoco.h>

/* the layout of mjData.userdata (twin.plant.coil_current.STATE_*) */
#define STEPS_LEFT 0
#define COMMAND 1
#define CURRENT 2
#define PREVIOUS 3
#define STATE_SIZE 4
/* decay_n is the numeric's value DECAY + n, and it has DECAY + substeps values (twin.plant.coil_current) */
#define DECAY 4

void twin_coil_current(const mjModel* m, mjData* d) {
  int k = 0;
  while (k < m->nnumeric && strcmp(m->names + m->name_numericadr[k], "drive_lag")) k++;
  if (k == m->nnumeric) return;  /* not a model of the stage twin */
  if (m->nuserdata < STATE_SIZE) {
    mju_error("twin_coil_current: the model has the numeric 'drive_lag' but %d userdata values; expected %d",
              (int)m->nuserdata, STATE_SIZE);
    return;
  }
  mjtNum* state = d->userdata;
  int left = (int)state[STEPS_LEFT];
  if (left <= 0) return;  /* no sample in progress */
  const mjtNum* w = m->numeric_data + m->numeric_adr[k];
  int size = m->numeric_size[k];
  int actuator = size > DECAY ? (int)w[0] : -1;
  int steps = size > DECAY ? (int)w[1] : 0;
  int settled = size > DECAY ? (int)w[2] : 0;
  if (size != DECAY + steps || steps < 1 || settled < 1 || settled > steps || left > steps || actuator < 0
      || actuator >= m->nu) {
    mju_error("twin_coil_current: numeric 'drive_lag' has %d values (actuator %d, %d steps, settled after %d) "
              "and %d steps left; expected 4 + steps values, 1 <= settled <= steps, steps left <= steps, an actuator "
              "of the model's %d", size, actuator, steps, settled, left, (int)m->nu);
    return;
  }
  int n = steps - left;
  double u = state[COMMAND], i = state[CURRENT], previous = state[PREVIOUS];
  double current;
  if (n == 0) {
    current = 0.5 * (previous + u) + (i - previous) * w[3] + (i - u) * w[4];
  } else if (n < settled) {
    current = u + (i - u) * w[DECAY + n];
  } else {
    current = u;
  }
  d->ctrl[actuator] = current;
  state[STEPS_LEFT] = left - 1;
}
