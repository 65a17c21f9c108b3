#pragma once
// Stage 7, step 1 of Mixed-Integer Quadrangulation (Bommes, Zimmer, Kobbelt 2009, §4; paper §2.3
// "Junctions"): a smooth 4-RoSy cross field on a junction patch whose crosses align with the
// patch boundary, i.e. with the interfaces ("we simply require the quads to align with the boundary
// defined by the interfaces").
//
// Formulation. Each face f has a tangent frame (x_f, y_f) and a representation vector
// u_f = e^{4iθ_f} (Knöppel, Crane, Pinkall, Schröder 2013, "Globally optimal direction fields"):
// the four directions θ_f + k·π/2 of a cross map to one complex number, so no integer period jump
// appears in the energy. The smoothness energy is Σ_e w_e |u_f − r_e u_g|² over interior edges
// (w_e = |e|²/(A_f + A_g), r_e = e^{4iρ_e} the Levi-Civita transport from g's frame to f's).
//   1. Boundary faces are fixed to u = e^{4iα} (α the angle of their boundary edge; a face with two
//      boundary edges takes the normalised sum of both) and the energy is minimised over the other
//      faces: one sparse SPD solve (Eigen SimplicialLDLT), the global optimum of the relaxed
//      problem. (A patch without boundary takes the smallest eigenvector instead, by inverse
//      iteration, as in Knöppel et al.)
//   2. Optional (smoothing_sweeps > 0, off by default): Gauss-Seidel sweeps in face order with
//      |u| = 1 held, the unit-length energy of MIQ's angle formulation. The relaxed optimum lets
//      |u| shrink near singularities; on every patch tested so far (hemisphere, spheres with 3 and
//      4 holes, the tree phantom's junctions) it already has index ±1/4 singularities only, so
//      the sweeps are kept as an option, not a default. Deterministic either way.
//
// Output conventions (used by the cut graph and the parametrisation):
//   θ_f            angle of one cross direction in (x_f, y_f), radians;
//   ρ_e            α_{f0}(e) − α_{f1}(e): maps an angle in face f1's frame to face f0's
//                  (f0 = face of halfedge 0 of e, f1 = face of halfedge 1);
//   p_e            the period jump: θ_{f0} ≈ θ_{f1} + ρ_e − p_e·π/2, p_e = round(…); 0 on the
//                  boundary;
//   singularities  vertices whose index (quarter_turns/4) is not 0, interior and boundary. The
//                  index at v is (K_v + Σ d_e)/2π with K_v the angle defect (2π − Σβ inside,
//                  π − Σβ on the boundary) and d_e the field's turn across each edge of v's fan;
//                  Poincaré–Hopf: Σ index = χ.
#include "angiomesh/mesh/mesh.h"

#include <Eigen/Core>
#include <cstdint>
#include <vector>

namespace angiomesh::junctions {

struct CrossFieldOptions {
  int smoothing_sweeps = 0;  // unit-length Gauss-Seidel sweeps after the linear solve; 0 keeps
                             // the relaxed (Knöppel) field, [0, 100000]
};

struct Singularity {
  int32_t vertex = 0;         // vertex index of the patch
  int32_t quarter_turns = 0;  // the index times 4 (+1: valence 3 in the quad mesh, −1: valence 5)
  bool on_boundary = false;
};

struct CrossField {
  std::vector<Eigen::Vector3d> frame_x, frame_y;  // #F unit tangent frame per face
  std::vector<double> theta;                      // #F, radians, one direction of the cross
  std::vector<char> constrained;                  // #F, 1 where a boundary edge fixed θ
  std::vector<double> transport;                  // #E, ρ_e (radians)
  std::vector<int32_t> period_jump;               // #E, p_e
  std::vector<Singularity> singularities;         // sorted by vertex
  double solve_seconds = 0, smoothing_seconds = 0;
};

// The boundary-aligned cross field of `patch` (a triangle mesh, manifold, oriented, one
// component). Throws InvalidInput if the patch is empty, has a non-triangle face, a degenerate
// face (area ≤ 1e-14·h²) or a face with three boundary edges; InternalError if the solve fails.
CrossField cross_field(const TriMesh& patch, const CrossFieldOptions& options = {});

// The 3D direction of the cross's first branch in face f (unit, tangent).
Eigen::Vector3d direction(const CrossField& field, int32_t face);

// Recomputes period jumps and singularities from field.theta (after combing, or any edit of θ).
void update_jumps_and_singularities(const TriMesh& patch, CrossField& field);

}  // namespace angiomesh::junctions
