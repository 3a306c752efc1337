/* One controller sample of the electronics behind the DAQ card in one C call: the same doubles as the Python
 * reference in StageHardware.advance (twin/hardware/stage_hardware.py, twin/hardware/electronics.py), operation
 * for operation; compiled at first use by twin.hardware.compiled_electronics.compiled_electronics() with
 * -ffp-contract=off (no fused multiply-adds), and checked bit for bit against the reference by the tests.
 *
 * For the held codes and the sample's noise row (d1, d2_u1, d2_u2, d3, d5, d6, d7):
 *   DACs:        c = code clipped to [code_min, code_max], V = c LSB (+ the INL/DNL error of code c, V)
 *   summer:      V_drive = -((V1 + d1 + d2_u1) RF/R1 + (V2 + d6 + d2_u2) RF/R2) + d7, clipped at +-rail (V)
 *   back-EMF:    Kf v: Kf = F / i of the last physics step (the gain MuJoCo applied), or kf_table.h's Kf(x, 0)
 *                at i = 0, v and x the head's velocity and position along the tendon (m/s, m)
 *   drive:       I = T V_drive + I0 + d3, through the dead band if any, limited to +-I_max and to the
 *                compliance (+-V_c - Kf v) / R (A); a coil-open fault makes it 0 A, limited
 *   drive lag:   the sample's hold for coil_current.c (command u, the coil current at the sample's start, the
 *                previous command) written to mjData.userdata, the lag's current advanced to the sample's end
 *   head force:  d5 plus a wire-snag fault's force on the head along x, held over the sample (N)
 * The inputs, outputs and the lag's state are doubles in io (the layout below, twin.hardware.compiled_electronics
 * .IO_*): Python owns them, so they survive a MuJoCo reset of the data inside the sample. Nothing is checked
 * here: the board is filled by Python from checked objects, once per run; this is called from Python through
 * ctypes, outside mj_step, so it must not call mju_error.
 */
#include "kf_table.h"

/* the layout of io (twin.hardware.compiled_electronics.IO_*) */
#define CODE1 0        /* in: the codes the DACs output this sample */
#define CODE2 1
#define ROW 2          /* in: the sample's row of the noise chunk */
#define COMPLIANCE 3   /* in: the drive's compliance voltage (V), a sagging supply's under a fault */
#define COIL_OPEN 4    /* in: 1 while a coil-open fault acts */
#define SNAG 5         /* in: a wire-snag fault's force on the head (N) */
#define LAG_CURRENT 6  /* state: the drive lag's coil current at the present sample time (A) */
#define LAG_COMMAND 7  /* state: the previous sample's command (A) */
#define DRIVE_V 8      /* out: the drive's input voltage (V) */
#define COMMAND 9      /* out: the commanded coil current (A) */
#define CLIP1 10       /* out: 1 if DAC1's code was clipped, ... */
#define CLIP2 11
#define RAIL 12
#define LIMITED 13
#define SATURATED 14   /* out: 1 if any of the four */
#define NOISE_COLUMNS 7

typedef struct { double code_min, code_max, lsb_V; const double* error_V; } dac;

/* the board: pointers into MjData's buffers and the run's arrays, fixed for their lifetime (ctypes.Structure
 * twin.hardware.compiled_electronics.Board) */
typedef struct {
  double* io;
  const double* noise;          /* the noise chunk, rows of NOISE_COLUMNS */
  const double* kf_table;       /* the model's numeric "kf_table" */
  const double* qpos;
  const double* qvel;
  const double* ctrl;           /* the coil's control: the current the last physics step applied */
  const double* actuator_force; /* the coil's force in the last physics step */
  double* hold;                 /* userdata[STATE_COMMAND .. STATE_PREVIOUS] (coil_current.c) */
  double* head_force;           /* xfrc_applied[head][0] */
  const int* term_dof;          /* the head's position and velocity: sum of coef qpos[dof] (qvel[dof]) */
  const double* term_coef;
  int nterms;
  dac dac1, dac2;
  double gain1, gain2, rail_V;
  double transconductance_A_per_V, offset_A, deadband_A, resistance_ohm, current_limit_A;
  double knee_A, sample_decay;
} board;

static double dac_volts(const dac* p, double code, double* clipped) {
  double c = code < p->code_min ? p->code_min : (code > p->code_max ? p->code_max : code);
  double v = c * p->lsb_V;
  if (p->error_V) v += p->error_V[(long)(c - p->code_min)];
  *clipped = c != code;
  return v;
}

static double along_tendon(const board* b, const double* values) {
  double total = 0.0;
  for (int k = 0; k < b->nterms; k++) total += b->term_coef[k] * values[b->term_dof[k]];
  return total;
}

void twin_electronics_sample(board* b) {
  double* io = b->io;
  const double* d = b->noise + (long)io[ROW] * NOISE_COLUMNS;
  double v1 = dac_volts(&b->dac1, io[CODE1], &io[CLIP1]);
  double v2 = dac_volts(&b->dac2, io[CODE2], &io[CLIP2]);
  /* the summer (SummingAmplifierModel.drive_voltage) */
  double vd = -(((v1 + d[0]) + d[1]) * b->gain1 + ((v2 + d[5]) + d[2]) * b->gain2) + d[6];
  io[RAIL] = 0.0;
  if (vd > b->rail_V) {
    vd = b->rail_V;
    io[RAIL] = 1.0;
  } else if (vd < -b->rail_V) {
    vd = -b->rail_V;
    io[RAIL] = 1.0;
  }
  /* the back-EMF (StageHardware._force_constant times the head's velocity) */
  double i_last = *b->ctrl;
  double kf = i_last != 0.0 ? *b->actuator_force / i_last
                            : plant_kf(b->kf_table, along_tendon(b, b->qpos), 0.0, b->knee_A);
  double back_emf = kf * along_tendon(b, b->qvel);
  /* the drive (CurrentDriveModel.current, dead_band) */
  double i = b->transconductance_A_per_V * vd + b->offset_A + d[3];
  double band = b->deadband_A;
  if (band != 0.0) i = i > band ? i - band : (i < -band ? i + band : 0.0);
  double vc = io[COMPLIANCE], r = b->resistance_ohm, limit = b->current_limit_A;
  double high = (vc - back_emf) / r, low = (-vc - back_emf) / r;
  high = high < limit ? high : limit;
  low = low > -limit ? low : -limit;
  double limited = 1.0;
  if (i > high) {
    i = high;
  } else if (i < low) {
    i = low;
  } else {
    limited = 0.0;
  }
  if (io[COIL_OPEN] != 0.0) {  /* the drive's output runs to its compliance and no current flows */
    i = 0.0;
    limited = 1.0;
  }
  /* the drive lag's hold (DriveLag.hold) */
  double start = io[LAG_CURRENT];
  b->hold[0] = i;
  b->hold[1] = start;
  b->hold[2] = io[LAG_COMMAND];
  io[LAG_CURRENT] = i + (start - i) * b->sample_decay;
  io[LAG_COMMAND] = i;
  *b->head_force = d[4] + io[SNAG];
  io[DRIVE_V] = vd;
  io[COMMAND] = i;
  io[LIMITED] = limited;
  io[SATURATED] = io[CLIP1] != 0.0 || io[CLIP2] != 0.0 || io[RAIL] != 0.0 || limited != 0.0;
}
