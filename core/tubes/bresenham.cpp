// Bresenham helpers of the tube mesher (core/tubes/bresenham.h).
#include "angiomesh/tubes/bresenham.h"

#include "angiomesh/util/error.h"

#include <cstdint>
#include <string>

namespace angiomesh::tubes {

std::vector<Cell> bresenham_line(int dx, int dy) {
  if (dx < 0 || dy < 0) {
    throw InvalidInput("tubes", "bresenham_line: negative extent (" + std::to_string(dx) + ", " +
                                    std::to_string(dy) + ")");
  }
  const bool x_major = dx >= dy;
  const int64_t major = x_major ? dx : dy, minor = x_major ? dy : dx;
  std::vector<Cell> cells;
  cells.reserve(static_cast<size_t>(major) + 1);
  for (int64_t a = 0; a <= major; ++a) {
    // Integer form of floor(a·minor/major + 1/2): the incremental error term of Bresenham's
    // algorithm gives the same cells; this form is exact and needs no state.
    const int64_t b = major == 0 ? 0 : (2 * a * minor + major) / (2 * major);
    cells.push_back(x_major ? Cell{static_cast<int>(a), static_cast<int>(b)}
                            : Cell{static_cast<int>(b), static_cast<int>(a)});
  }
  return cells;
}

std::vector<int> transition_rings(int rings, int transitions) {
  if (rings < 0 || transitions < 0 || transitions > rings) {
    throw InvalidInput("tubes", "transition_rings: need 0 <= transitions (" +
                                    std::to_string(transitions) + ") <= rings (" +
                                    std::to_string(rings) + ")");
  }
  std::vector<int> result;
  const std::vector<Cell> line = bresenham_line(rings, transitions);
  for (size_t k = 1; k < line.size(); ++k) {
    if (line[k].y != line[k - 1].y) result.push_back(line[k].x);
  }
  return result;
}

std::vector<Cell> ring_connection(int m, int n) {
  if (m < 1 || n < 1) {
    throw InvalidInput("tubes", "ring_connection: rings need at least one sample (" +
                                    std::to_string(m) + ", " + std::to_string(n) + ")");
  }
  return bresenham_line(m, n);
}

}  // namespace angiomesh::tubes
