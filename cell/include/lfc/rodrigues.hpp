// Rodrigues' formula, the one copy the extensions share (the obstacle motions and camera
// noise of cell/core/_motions.cpp, the leader paths of leader_sim/core/_paths.cpp):
//   Exp(θ k) = cos θ I + sin θ [k]x + (1 − cos θ) k kᵀ   for a unit axis k = (x, y, z),
// entry by entry in the order of the Python code it replaced (test/paths_reference.exp_so3).
#pragma once

#include <cmath>

namespace lfc {

// The rotation by `angle` [rad] about the unit axis (x, y, z), row major into out[0:9].
inline void rodrigues(double x, double y, double z, double angle, double* out) {
  const double s = std::sin(angle), c = std::cos(angle), t = 1.0 - c;
  out[0] = c + t * x * x;
  out[1] = t * x * y - s * z;
  out[2] = t * x * z + s * y;
  out[3] = t * x * y + s * z;
  out[4] = c + t * y * y;
  out[5] = t * y * z - s * x;
  out[6] = t * x * z - s * y;
  out[7] = t * y * z + s * x;
  out[8] = c + t * z * z;
}

}  // namespace lfc
