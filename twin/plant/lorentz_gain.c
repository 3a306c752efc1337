/* The Lorentz-force gain as a C callback for mjcb_act_gain: the same function as
 * twin.plant.actuator.kf_from_table / lorentz_gain (the Python reference), compiled at first use by
 * twin.plant.actuator.compiled_lorentz_gain() and checked bit-for-bit against it by the tests.
 *
 * The table is the numeric whose index is the actuator's gainprm[0], laid out as
 * [n, gap_widening_per_A, x_1..x_n, push_1..push_n, pull_1..pull_n]; x is the actuator's tendon length
 * (the head's absolute position) and i its activation (the coil current). Returns Kf in N/A.
 */
#include <math.h>
#include <mujoco/mujoco.h>

static double kf_from_table(const mjtNum* table, double x, double current) {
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
  double widening = table[1] * fabs(current);
  if (widening != 0.0) {
    double mean = 0.5 * (push + pull);
    push = mean + (push - mean) * (1.0 + widening);
    pull = mean + (pull - mean) * (1.0 + widening);
  }
  return current >= 0.0 ? push : pull;
}

mjtNum twin_lorentz_gain(const mjModel* m, const mjData* d, int id) {
  int k = (int)m->actuator_gainprm[id * mjNGAIN];
  const mjtNum* table = m->numeric_data + m->numeric_adr[k];
  int tendon = m->actuator_trnid[2 * id];
  return kf_from_table(table, d->ten_length[tendon], d->act[m->actuator_actadr[id]]);
}
