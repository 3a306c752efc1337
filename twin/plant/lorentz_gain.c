/* The Lorentz-force gain as a C callback for mjcb_act_gain: the same function as
 * twin.plant.actuator.plant_force_constant / lorentz_gain (the Python reference),
 * compiled at first use by twin.plant.actuator.compiled_lorentz_gain() with -ffp-contract=off (no fused
 * multiply-adds, so the arithmetic is the Python one's, operation for operation) and checked bit-for-bit
 * against it by the tests.
 *
 * The table is the numeric named "kf_table" whose index is the actuator's gainprm[0], laid out as
 * [n, gap_widening_per_A, x_1..x_n, push_1..push_n, pull_1..pull_n]; x is the actuator's tendon length
 * (the head's absolute position) and i its control (the coil current); gainprm[1] is the asymmetry's knee
 * current i_k (A). Returns Kf = mean + (push - mean) (1 + gamma |i|) tanh(i / i_k) in N/A: smooth in i, the mean
 * (the Lorentz constant) at i = 0 from both sides, the table's push or pull constant for |i| >> i_k; i_k = 0 is
 * the hard switch by the sign of i.
 * A model whose user-gain actuator does not point at such a table is refused with mju_error (the Python
 * bindings raise mujoco.FatalError) instead of reading memory that is not a table.
 */
#include <math.h>
#include <string.h>
#include <mujoco/mujoco.h>

static double plant_kf(const mjtNum* table, double x, double current, double knee) {
  int n = (int)table[0];
  int lo = 0, hi = n - 1, j;
  double frac;
  if (x <= table[2]) {
    j = 0;
    frac = 0.0;
  } else if (x >= table[1 + n]) {
    j = n - 2;
    frac = 1.0;
  } else {
    while (hi - lo > 1) {
      int mid = (lo + hi) / 2;
      if (table[2 + mid] <= x) lo = mid; else hi = mid;
    }
    j = lo;
    frac = (x - table[2 + j]) / (table[3 + j] - table[2 + j]);
  }
  double push = table[2 + n + j] + frac * (table[3 + n + j] - table[2 + n + j]);
  double pull = table[2 + 2 * n + j] + frac * (table[3 + 2 * n + j] - table[2 + 2 * n + j]);
  double mean = 0.5 * (push + pull);
  double half = 0.5 * (push - pull);
  double widening = 1.0 + table[1] * fabs(current);
  double side = knee > 0.0 ? tanh(current / knee) : (current >= 0.0 ? 1.0 : -1.0);
  return mean + half * widening * side;
}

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
