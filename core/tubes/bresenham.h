#pragma once
// Bresenham's line rasterisation, used twice by the tube mesher (paper §2.3 "Connecting rings",
// Fig. 4): to spread the t transition rings over the rings of a tube, and to connect two rings
// with m and n samples by quads and triangles.
#include <vector>

namespace angiomesh::tubes {

struct Cell {
  int x = 0, y = 0;
  bool operator==(const Cell&) const = default;
};

// The cells of the digital line from (0,0) to (dx,dy), dx, dy >= 0: one cell per unit step of the
// major axis (max(dx,dy) + 1 cells, the first (0,0), the last (dx,dy)); each step advances the
// major axis by one and the minor axis by 0 or 1. The minor coordinate is the exact rounding
// (halves up) of the real line, y = floor(x·dy/dx + 1/2) when dx >= dy. Throws InvalidInput on
// negative input (all three functions throw it on out-of-range arguments).
std::vector<Cell> bresenham_line(int dx, int dy);

// The transition rings among `rings` consecutive rings numbered 1..rings when `transitions` of
// them must be (0 <= transitions <= rings): the x at which the line (0,0)→(rings, transitions)
// steps up (Fig. 4a). Increasing; the gaps between consecutive ones differ by at most one.
std::vector<int> transition_rings(int rings, int transitions);

// How two closed rings are connected (Fig. 4b): ring A with m samples, ring B with n samples
// (m, n >= 1), sample 0 of A paired with sample 0 of B. The path is the line (0,0)→(m,n);
// cell (i,j) pairs A's sample i mod m with B's sample j mod n. Each step between consecutive
// cells is one face: a quad where both coordinates advance, a triangle where one does, so there
// are min(m,n) quads and |m − n| triangles.
std::vector<Cell> ring_connection(int m, int n);

}  // namespace angiomesh::tubes
