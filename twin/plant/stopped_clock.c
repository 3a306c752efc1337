/* A clock that stands still, for mjcb_time: MuJoCo's profiler timers (mjData.timer) read mjcb_time at the
 * start and end of each stage of every mj_step, five stages a step, and the Python bindings install a
 * monotonic clock there by default (a clock_gettime a read). The twin never reads those timers, and at ten
 * physics steps a sample the default clock costs about a third of the stepping; with this one the timers
 * still count their calls and add up 0 s. Installed for a run by twin.plant.timers.profiler_timers_stopped.
 */
#include <mujoco/mujoco.h>

mjtNum twin_stopped_clock(void) {
  return 0;
}
