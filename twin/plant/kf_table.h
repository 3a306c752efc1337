/* The plant's force constant Kf (N/A) from the model's numeric "kf_table", shared by lorentz_gain.c (the
 * Lorentz gain of each physics step) and twin/hardware/electronics.c (the back-EMF Kf v of each sample); the
 * same function as twin.plant.actuator.plant_force_constant (the Python reference), operation for operation.
 *
 * table = [n, gap_widening_per_A, x_1..x_n, push_1..push_n, pull_1..pull_n]; x the head's absolute position
 * (m), current the coil current (A), knee the asymmetry's knee current i_k (A). Kf = mean + (push - mean)
 * (1 + gamma |i|) tanh(i / i_k): the mean (the Lorentz constant) at i = 0 from both sides, the table's push or
 * pull constant for |i| >> i_k; i_k = 0 is the hard switch by the sign of i. Linear in x between the table's
 * positions, held beyond its ends. The caller has checked the table's shape (n >= 2, 2 + 3 n values).
 */
#ifndef TWIN_KF_TABLE_H
#define TWIN_KF_TABLE_H

#include <math.h>

static double plant_kf(const double* table, double x, double current, double knee) {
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

#endif
