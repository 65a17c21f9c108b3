#pragma once
// Stage 7, step 3 of Mixed-Integer Quadrangulation (Bommes, Zimmer, Kobbelt 2009: the global
// parametrization and its greedy mixed-integer solver; paper §2.3 "Junctions"): a seamless (u, v)
// parametrisation of the cut-open junction patch whose integer iso-lines are the quad edges.
//
// Unknowns: (u, v) per wedge of the cut graph (the vertices of the cut-open disk) and a
// translation t_e = (t_u, t_v) per cut edge that is not a boundary edge.
//   Energy      Σ_f A_f (‖∇u − X_f/h‖² + ‖∇v − X_f^⊥/h‖²), X_f the combed field's first branch,
//               X_f^⊥ = n_f × X_f, h the target edge length; ∇ the per-face linear gradient.
//   Transitions across a cut edge e (face f0 of halfedge 0, f1 of halfedge 1), at both of its
//               vertices: (u, v)|f0 = R^{r_e} (u, v)|f1 + t_e, R the quarter turn (a, b) ↦ (−b, a),
//               r_e = cut.rotation[e].
//   Boundary    along each boundary edge the coordinate perpendicular to the field branch that
//               the edge follows (v if it follows X, u if X^⊥) is constant: the interfaces are
//               iso-lines.
//   Fixed       the first wedge of the lowest-index singular vertex (else wedge 0) is (0, 0), which
//               removes the translation null space.
//   Integers    t_e, (u, v) at every wedge of a singular vertex, and the constant coordinate of
//               each boundary edge.
// All equalities are linear and are eliminated exactly (a sparse Gaussian elimination in the style
// of CoMISo's constrained solver: each constraint expresses one variable through the others; a
// constraint that reduces to 0 = 0 is redundant and dropped). The energy is then a least squares
// problem in the remaining free variables, solved by its normal equations (Eigen SimplicialLDLT).
// Greedy rounding (MIQ), in batches (CoMISo's "multiple rounding"): solve the relaxed problem;
// round every undetermined quantity of the current class within 0.2 of an integer (at least the
// nearest one), nearest first, each added as an equality and eliminated at once; then one solve.
// After 12 solves in a pass the rest of each class is rounded at once. Classes: boundary
// iso-values, then singular wedges, then translations (a translation rounded before the
// singularity its cut ends at can imply a half-integer singularity, t = (I − R^r)·x_s). A rounding
// that leaves an already-determined integer quantity fractional takes the other neighbouring
// integer (a constant shift of the last elimination, no re-elimination); if fractions remain, the
// pass is repeated with the singularities first and the better order kept. An interior −1/4
// singular coordinate and the iso-line of an interface corner of a face around it round at least
// one unit apart, on the side of the relaxed solution (rounded onto the iso-line, the fan between
// them collapses: a singularity one ring from an interface). If (u, v) folds, up to
// 5 re-solves with stiffened faces keep the integers; then the whole rounding is re-run with the
// stiffened weights (MIQ's local stiffening), up to stiffening_iterations times and until 150
// solves; the least folded pass is returned.
// Solves: the rounded integers are fixings x_v = n of single variables, and between two
// stiffenings the weights do not change, so the normal equations over the free variables of the
// transitions, interfaces and null space are factorised once per pass and each rounding solve adds
// the fixings through their Schur complement C M⁻¹ Cᵀ (its Cholesky factor grown one fixing at a
// time, M⁻¹Cᵀ's forward half sparse along the elimination tree); only the stiffened re-solves
// with the integers kept factorise the eliminated system (its ordering kept while its pattern is).
#include "angiomesh/junctions/cross_field.h"
#include "angiomesh/junctions/cut_graph.h"
#include "angiomesh/mesh/mesh.h"

#include <Eigen/Core>
#include <cstdint>
#include <vector>

namespace angiomesh::junctions {

enum class Rounding {
  kGreedy,  // MIQ's greedy rounding: integer translations, singularities and boundary iso-values
  kNone,    // the relaxed (continuous) solution with the same equalities; for comparison
};

// How the solves of a rounding pass are done; the same minimiser either way (to round-off).
enum class RoundingSolves {
  kSchurComplement,  // one factorisation per pass (per stiffening), the fixed integers added
                     // through their Schur complement: a back substitution per solve
  kFactorise,        // the eliminated system factorised for every solve; for comparison
};

struct ParametrisationOptions {
  double target_edge_length = 0;     // h, in the patch's units (mm); must be > 0
  Rounding rounding = Rounding::kGreedy;  // how integer quantities are treated
  int stiffening_iterations = 10;    // rounding passes re-run with stiffened faces while (u, v)
                                     // folds, [0, 100]
  RoundingSolves solves = RoundingSolves::kSchurComplement;  // how a pass's solves are done
};

struct Transition {
  int32_t edge = 0;       // the cut edge (not a boundary edge) of the patch
  int32_t rotation = 0;   // r_e in [0, 4)
  Eigen::Vector2d translation = Eigen::Vector2d::Zero();  // t_e (integers after greedy rounding)
};

struct Parametrisation {
  std::vector<Eigen::Vector2d> wedge_uv;   // #wedges, (u, v) per wedge of the cut graph
  std::vector<Eigen::Vector2d> corner_uv;  // #F·3, (u, v) of corner k of face f at 3f + k (the
                                           // order of cut.corner_wedge)
  std::vector<Transition> transitions;     // one per cut edge that is not a boundary edge
  double energy = 0;                 // the MIQ energy of the result (dimensionless)
  double relaxed_energy = 0;         // the energy of the first, continuous solve
  int64_t integer_quantities = 0;    // integer quantities considered (before redundancy)
  int64_t rounded = 0;               // those fixed by a rounding step (the rest were implied)
  int64_t solves = 0;                // solves (least-squares minimisations), all passes
  int64_t stiffening_iterations = 0;  // rounding passes after the first
  int64_t stiffened_solves = 0;       // re-solves with stiffened faces and the integers kept
  int64_t full_solves = 0;  // of `solves`, those that factorised the eliminated system (the rest
                            // reused the pass's factorisation through the Schur complement)
  int64_t flipped_faces = 0;         // faces with (u, v) signed area ≤ 0
  double max_constraint_residual = 0;  // largest violation of a transition or boundary equality
  double seconds = 0;
};

// Preconditions: `field` is cross_field(patch) and `cut` is cut_graph(patch, field); the combed
// field is cut.field (`field` only checks sizes). Throws InvalidInput if target_edge_length is not
// positive and finite or the inputs do not belong to `patch`; InternalError if the constraints are
// inconsistent or the factorisation fails.
Parametrisation parametrise(const TriMesh& patch, const CrossField& field, const CutGraph& cut,
                            const ParametrisationOptions& options);

}  // namespace angiomesh::junctions
