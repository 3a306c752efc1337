/* The Lorentz-force gain as a C callback for mjcb_act_gain: the same function as
 * twin.plant.actuator.plant_force_constant / lorentz_gain (the Python reference),
 * compiled at first use by twin.plant.actuator.compiled_lorentz_gain() with -ffp-contract=off (no fused
 * multiply-adds, so the arithmetic is the Python one's, operation for operation) and checked bit-for-bit
 * against it by the tests.
 *
 * The table is the numeric named "kf_table" whose index is the actuator's gainprm[0], laid out as
 * [n, gap_widening_per_A, x_1..x_n, push_1..push_n, pull_1..pull_n]; x is the actuator's tendon length
 * (the head's absolute position) and i its control (the coil current); gainprm[1] is the asymmetry's knee
 * current i_k (A). Returns Kf in N/A, kf_table.h's plant_kf (shared with the back-EMF of
 * twin/hardware/electronics.c).
 * A model whose user-gain actuator does not point at such a table is refused with mju_error (the Python
 * bindings raise mujoco.FatalError) instead of reading memory that is not a table.
 */
#include <string.h>
#include <mujoco/mujoco.h>
#include "kf_table.h"

mjtNum twin_lorentz_gain(const mjModel* m, const mjData* d, int id) {
  double index = m->actuator_gainprm[id * mjNGAIN];
  int k = (int)index;
  if (index != (double)k || k < 0 || k >= m->nnumeric || strcmp(m->names + m->name_numericadr[k], "kf_table")) {
    mju_error("twin_lorentz_gain: actuator %d's gainprm[0] = %g names no numeric 'kf_table' (the model has %d "
              "numerics): not a model of the stage twin", id, index, (int)m->nnumeric);
    return 0;
  }
  const mjtNum* table = m->numeric_data + m->numeric_adr[k];
  int size = m->numeric_size[k];
  int n = size > 0 ? (int)table[0] : 0;
  if (n < 2 || size != 2 + 3 * n || table[0] != (double)n) {
    mju_error("twin_lorentz_gain: numeric 'kf_table' has %d values, header n = %g; expected 2 + 3 n with n >= 2",
              size, size > 0 ? table[0] : 0.0);
    return 0;
  }
  int tendon = m->actuator_trnid[2 * id];
  return plant_kf(table, d->ten_length[tendon], d->ctrl[id], m->actuator_gainprm[id * mjNGAIN + 1]);
}
