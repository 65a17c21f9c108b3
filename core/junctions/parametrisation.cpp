#include "angiomesh/junctions/parametrisation.h"

#include "angiomesh/junctions/patch_internal.h"
#include "angiomesh/util/error.h"

#include <spdlog/spdlog.h>
#include <Eigen/SparseCholesky>
#include <Eigen/SparseCore>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <map>
#include <numeric>
#include <optional>
#include <set>
#include <tuple>

namespace angiomesh::junctions {
namespace {

using Eigen::Vector2d;
using Eigen::Vector3d;
using Row = std::map<int32_t, double>;  // a sparse linear form over the variables

constexpr double kDrop = 1e-12;  // coefficients below this after elimination are zero

// Linear equalities eliminated one by one (CoMISo-style): every eliminated variable is an affine
// expression in the free variables only, so a new equality is reduced by substitution, then
// solved for its largest coefficient, and that variable is substituted into the others.
class Eliminator {
 public:
  explicit Eliminator(int32_t n) : expr_(size_t(n)), users_(size_t(n)) {}

  struct Expr {
    Row terms;  // free variable → coefficient
    double constant = 0;
  };

  // `row` · x = rhs in terms of free variables only.
  Expr reduce(const Row& row, double rhs = 0) const {
    Expr out;
    out.constant = rhs;
    for (const auto& [i, a] : row) {
      if (const auto& e = expr_[size_t(i)]) {
        for (const auto& [j, c] : e->terms) out.terms[j] += a * c;
        out.constant -= a * e->constant;
      } else {
        out.terms[i] += a;
      }
    }
    std::erase_if(out.terms, [](const auto& t) { return std::abs(t.second) < kDrop; });
    return out;
  }

  // Adds row · x = rhs. Returns the residual |rhs − row · x| of a redundant equality (0 when the
  // equality eliminated a variable). The substitution is logged so that shift_last() can change
  // the right-hand side of this last equality afterwards.
  double add(const Row& row, double rhs) {
    last_pivot_ = -1;
    last_users_.clear();
    last_fixing_ = fixings_.size() + 1;
    Expr r = reduce(row, rhs);
    if (r.terms.empty()) return std::abs(r.constant);
    int32_t p = r.terms.begin()->first;
    for (const auto& [i, a] : r.terms)
      if (std::abs(a) >= std::abs(r.terms.at(p))) p = i;
    const double ap = r.terms.at(p);
    Expr e;
    e.constant = r.constant / ap;
    for (const auto& [j, a] : r.terms)
      if (j != p) e.terms[j] = -a / ap;
    for (int32_t u : users_[size_t(p)]) {  // substitute p into every expression using it
      Expr& eu = *expr_[size_t(u)];
      const double c = eu.terms.at(p);
      last_users_.emplace_back(u, c);
      eu.terms.erase(p);
      eu.constant += c * e.constant;
      for (const auto& [j, a] : e.terms) {
        double& t = eu.terms[j];
        t += c * a;
        if (std::abs(t) < kDrop) {
          eu.terms.erase(j);
          users_[size_t(j)].erase(u);
        } else {
          users_[size_t(j)].insert(u);
        }
      }
    }
    users_[size_t(p)].clear();
    for (const auto& [j, a] : e.terms) users_[size_t(j)].insert(p);
    expr_[size_t(p)] = std::move(e);
    last_pivot_ = p;
    last_coefficient_ = ap;
    ++eliminated_;
    return 0;
  }

  // Adds the equality x_var = value (add() with a one-term row) and logs it in fixings() when it
  // eliminated a variable.
  double fix(int32_t var, double value) {
    const double residual = add(Row{{var, 1.0}}, value);
    if (last_pivot_ >= 0) {
      fixings_.emplace_back(var, value);
      last_fixing_ = fixings_.size();
    }
    return residual;
  }
  // The (variable, value) equalities fix() added, in order, each independent of the others and of
  // the add() rows before it.
  const std::vector<std::pair<int32_t, double>>& fixings() const { return fixings_; }

  // Changes the right-hand side of the last add() by delta (no-op if it was redundant): the
  // elimination is linear, so only the constants of the pivot and of its users move.
  void shift_last(double delta) {
    if (last_pivot_ < 0) return;
    if (last_fixing_ == fixings_.size()) fixings_.back().second += delta;
    const double d = delta / last_coefficient_;
    expr_[size_t(last_pivot_)]->constant += d;
    for (const auto& [u, c] : last_users_) expr_[size_t(u)]->constant += c * d;
  }

  // Calls f(i) for each variable whose expression the last add() or shift_last() changed: the
  // only ones that can have become determined (a determined variable has no terms, so later
  // eliminations never touch it again).
  template <class F>
  void for_touched(F&& f) const {
    if (last_pivot_ < 0) return;
    f(last_pivot_);
    for (const auto& [u, c] : last_users_) f(u);
  }

  // Variable i is fixed to a constant by the equalities so far.
  bool determined(int32_t i) const {
    return expr_[size_t(i)] && expr_[size_t(i)]->terms.empty();
  }
  double constant(int32_t i) const { return expr_[size_t(i)]->constant; }
  // The value of variable i when the free variables take their values in x.
  double value(int32_t i, const Eigen::VectorXd& x) const {
    if (!expr_[size_t(i)]) return x[i];
    double v = expr_[size_t(i)]->constant;
    for (const auto& [j, c] : expr_[size_t(i)]->terms) v += c * x[j];
    return v;
  }

  bool is_free(int32_t i) const { return !expr_[size_t(i)]; }
  const Expr& expr(int32_t i) const { return *expr_[size_t(i)]; }
  int32_t size() const { return int32_t(expr_.size()); }
  int32_t eliminated() const { return eliminated_; }

 private:
  std::vector<std::optional<Expr>> expr_;
  std::vector<std::set<int32_t>> users_;  // free variable → eliminated variables using it
  int32_t eliminated_ = 0;
  int32_t last_pivot_ = -1;  // the variable the last add() eliminated, −1 if redundant
  double last_coefficient_ = 1;
  std::vector<std::pair<int32_t, double>> last_users_;  // (expression, coefficient of the pivot)
  std::vector<std::pair<int32_t, double>> fixings_;
  size_t last_fixing_ = 0;  // fixings_.size() after the last add() if it was a logged fix()
};

double evaluate(const Row& row, const Eigen::VectorXd& x) {
  double s = 0;
  for (const auto& [i, a] : row) s += a * x[i];
  return s;
}

// The quarter turn R^r, R(a, b) = (−b, a).
Eigen::Matrix2d quarter_turns(int32_t r) {
  Eigen::Matrix2d R;
  R << 0, -1, 1, 0;
  Eigen::Matrix2d out = Eigen::Matrix2d::Identity();
  for (int32_t k = 0; k < ((r % 4) + 4) % 4; ++k) out = R * out;
  return out;
}

struct EnergyRow {
  std::array<int32_t, 3> var;  // variable indices
  std::array<double, 3> coef;
  double rhs;
  int32_t face;
};

class Parametriser {
 public:
  Parametriser(const TriMesh& mesh, const CrossField& field, const CutGraph& cut,
               const ParametrisationOptions& options)
      : mesh_(mesh), field_(field), cut_(cut), options_(options) {}

  Parametrisation run() {
    const auto t0 = std::chrono::steady_clock::now();
    check_input();
    allocate_variables();
    energy_rows();             // Σ A ‖h∇u − X‖² + ‖h∇v − X^⊥‖²
    transition_constraints();  // (u, v)|f0 = R^{r_e} (u, v)|f1 + t_e on cut edges
    boundary_constraints();    // interfaces on iso-lines
    fix_null_space();          // one wedge at (0, 0)
    singularity_quantities();  // singular wedges at integer points
    const Eliminator equalities = *elim_;
    base_elim_ = &equalities;
    stiffness_.assign(mesh_.n_faces(), 1.0);
    max_solves_ = std::clamp<int64_t>(int64_t(kSolveWork / double(mesh_.n_faces())), 8,
                                      kMaxTotalSolves);
    max_pass_solves_ = int32_t(std::clamp<int64_t>(max_solves_ / 3, 2, kMaxSolves));
    Eigen::VectorXd best_x;
    int64_t best_folds = -1, best_rounded = 0;
    for (int32_t pass = 0;; ++pass) {
      elim_ = equalities;
      out_.rounded = 0;
      solve();
      if (pass == 0) {
        out_.relaxed_energy = energy();
        separations();
      }
      if (options_.rounding == Rounding::kNone) break;
      // MIQ's greedy mixed-integer rounding, many quantities per solve: interfaces first; if that
      // leaves a quantity at a fraction (the parity of the interfaces decides a singularity's
      // half-integer through det(I − R^r) = 2), once more with the singularities first.
      const Eigen::VectorXd relaxed = x_;
      std::optional<Eliminator> first_elim;
      Eigen::VectorXd first_x;
      int64_t first_rounded = 0, first_fractional = 0;
      for (int32_t order = 0; order < 2; ++order) {
        if (order == 1) {
          first_elim = std::move(elim_);
          first_x = x_;
          first_rounded = out_.rounded;
          elim_ = equalities;
          x_ = relaxed;
          out_.rounded = 0;
        }
        batched_rounding(order == 0 ? std::array<int32_t, 3>{0, 1, 2}
                                    : std::array<int32_t, 3>{1, 0, 2});
        const int64_t fractional = implied_fractions();
        if (order == 0) {
          first_fractional = fractional;
          if (fractional == 0 || out_.solves >= max_solves_) break;
        } else if (std::tuple(fractional, flips()) >=
                   std::tuple(first_fractional, int64_t(0))) {
          elim_ = std::move(first_elim);  // the second order is no better: keep the first
          x_ = std::move(first_x);
          out_.rounded = first_rounded;
        }
      }
      int64_t folds = flips() + implied_fractions() * int64_t(mesh_.n_faces());
      // Stiffening with the integers kept: one solve each. The next pass starts again from this
      // pass's weights, stiffened once.
      const std::vector<double> pass_stiffness = stiffness_;
      const Eigen::VectorXd rounded_x = x_;
      for (int32_t i = 0; folds > 0 && i < kFixedStiffening && out_.solves < max_solves_; ++i) {
        stiffen();
        solve();
        folds = flips() + implied_fractions() * int64_t(mesh_.n_faces());
        ++out_.stiffened_solves;
      }
      if (best_folds < 0 || folds < best_folds) {
        best_folds = folds;
        best_x = x_;
        best_rounded = out_.rounded;
      }
      if (folds == 0 || pass == options_.stiffening_iterations || out_.solves >= max_solves_)
        break;
      stiffness_ = pass_stiffness;
      base_.valid = false;
      x_ = rounded_x;
      stiffen();  // MIQ's local stiffening, then round again
      ++out_.stiffening_iterations;
    }
    if (best_folds >= 0) {
      x_ = std::move(best_x);
      out_.rounded = best_rounded;
    }
    write_result();
    out_.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    spdlog::debug(
        "junctions: parametrisation of {} wedges, {} rounded of {} integer quantities, "
        "{} solves, energy {:.4g} (relaxed {:.4g}), {} flipped, {:.3f} s",
        wedges_, out_.rounded, out_.integer_quantities, out_.solves, out_.energy,
        out_.relaxed_energy, out_.flipped_faces, out_.seconds);
    return std::move(out_);
  }

 private:
  void check_input() {
    const double h = options_.target_edge_length;
    if (!(h > 0) || !std::isfinite(h))
      throw InvalidInput("junctions", "parametrisation: target_edge_length " + std::to_string(h) +
                                          " is not a positive finite length");
    if (options_.stiffening_iterations < 0 || options_.stiffening_iterations > 100)
      throw InvalidInput("junctions", "parametrisation: stiffening_iterations " +
                                          std::to_string(options_.stiffening_iterations) +
                                          " is outside [0, 100]");
    const size_t nf = mesh_.n_faces();
    if (field_.theta.size() != nf || cut_.field.theta.size() != nf ||
        cut_.corner_wedge.size() != 3 * nf || cut_.cut.size() != mesh_.n_edges() ||
        cut_.rotation.size() != mesh_.n_edges())
      throw InvalidInput("junctions",
                         "parametrisation: the cross field or cut graph was not "
                         "computed on this patch");
    for (auto f : mesh_.faces())
      if (mesh_.valence(f) != 3)
        throw InvalidInput(
            "junctions", "parametrisation: face " + std::to_string(f.idx()) + " is not a triangle");
  }

  int32_t corner(OpenMesh::FaceHandle f, OpenMesh::VertexHandle v) const {
    int32_t k = 0;
    for (auto w : mesh_.fv_range(f)) {
      if (w == v) return 3 * f.idx() + k;
      ++k;
    }
    throw InternalError("junctions", "parametrisation: vertex not in its face");
  }
  int32_t wedge(OpenMesh::FaceHandle f, OpenMesh::VertexHandle v) const {
    return cut_.corner_wedge[size_t(corner(f, v))];
  }
  int32_t uv(int32_t w, int32_t c) const { return 2 * w + c; }

  void allocate_variables() {
    wedges_ = int32_t(cut_.wedge_vertex.size());
    for (auto e : mesh_.edges())
      if (cut_.cut[size_t(e.idx())] && !mesh_.is_boundary(e))
        out_.transitions.push_back({e.idx(), cut_.rotation[size_t(e.idx())], Vector2d::Zero()});
    variables_ = 2 * wedges_ + 2 * int32_t(out_.transitions.size());
    elim_.emplace(variables_);
  }

  // Per face, with the gradient basis ∇φ_k = n × (p_{k+2} − p_{k+1}) / 2A, four rows scaled by
  // h·√A: ∇u·X = 1/h, ∇u·X^⊥ = 0, ∇v·X = 0, ∇v·X^⊥ = 1/h.
  void energy_rows() {
    const double h = options_.target_edge_length;
    for (auto f : mesh_.faces()) {
      const auto p = face_points(mesh_, f);
      const Vector3d n2 = (p[1] - p[0]).cross(p[2] - p[0]);
      const double area = n2.norm() / 2;
      const Vector3d n = n2.normalized();
      const Vector3d X = direction(cut_.field, f.idx());
      const Vector3d Xp = n.cross(X);
      std::array<Vector3d, 3> grad;
      for (int k = 0; k < 3; ++k)
        grad[size_t(k)] = n.cross(p[size_t((k + 2) % 3)] - p[size_t((k + 1) % 3)]) / (2 * area);
      std::array<int32_t, 3> w;
      for (int k = 0; k < 3; ++k) w[size_t(k)] = cut_.corner_wedge[size_t(3 * f.idx() + k)];
      const double s = h * std::sqrt(area);
      for (int c = 0; c < 2; ++c)
        for (int d = 0; d < 2; ++d) {
          const Vector3d& axis = d == 0 ? X : Xp;
          EnergyRow row{};
          for (int k = 0; k < 3; ++k) {
            row.var[size_t(k)] = uv(w[size_t(k)], c);
            row.coef[size_t(k)] = s * grad[size_t(k)].dot(axis);
          }
          row.rhs = c == d ? std::sqrt(area) : 0.0;
          row.face = f.idx();
          energy_.push_back(row);
        }
    }
  }

  void add_equality(const Row& row, double rhs) {
    const double residual = elim_->add(row, rhs);
    if (residual > 1e-9)
      throw InternalError("junctions", "parametrisation: inconsistent constraints (residual " +
                                           std::to_string(residual) + ")");
    equalities_.emplace_back(row, rhs);
  }

  void add_quantity(int32_t variable, int32_t priority) {
    quantities_.push_back(variable);
    priority_.push_back(priority);
  }

  void transition_constraints() {
    for (size_t i = 0; i < out_.transitions.size(); ++i) {
      const auto e = OpenMesh::EdgeHandle(out_.transitions[i].edge);
      const auto h0 = mesh_.halfedge_handle(e, 0), h1 = mesh_.halfedge_handle(e, 1);
      const auto f0 = mesh_.face_handle(h0), f1 = mesh_.face_handle(h1);
      const Eigen::Matrix2d R = quarter_turns(out_.transitions[i].rotation);
      const int32_t t = 2 * wedges_ + 2 * int32_t(i);
      for (auto v : {mesh_.from_vertex_handle(h0), mesh_.to_vertex_handle(h0)}) {
        const int32_t a = wedge(f0, v), b = wedge(f1, v);
        for (int c = 0; c < 2; ++c) {
          Row row;
          row[uv(a, c)] += 1;
          for (int d = 0; d < 2; ++d)
            if (R(c, d) != 0) row[uv(b, d)] -= R(c, d);
          row[t + c] -= 1;
          add_equality(row, 0);
        }
      }
      for (int c = 0; c < 2; ++c) add_quantity(t + c, 2);
    }
  }

  // The edge follows X (v constant) or X^⊥ (u constant), whichever is closer.
  void boundary_constraints() {
    for (auto hb : mesh_.halfedges()) {
      if (!mesh_.is_boundary(hb)) continue;
      const auto h = mesh_.opposite_halfedge_handle(hb);
      const auto f = mesh_.face_handle(h);
      const Vector3d edge = to_eigen(mesh_.calc_edge_vector(h));
      const Vector3d X = direction(cut_.field, f.idx());
      const Vector3d n = to_eigen(mesh_.calc_face_normal(f));
      const int32_t c = std::abs(edge.dot(X)) >= std::abs(edge.dot(n.cross(X))) ? 1 : 0;
      const int32_t a = wedge(f, mesh_.from_vertex_handle(h));
      const int32_t b = wedge(f, mesh_.to_vertex_handle(h));
      add_equality(Row{{uv(a, c), 1.0}, {uv(b, c), -1.0}}, 0);
      add_quantity(uv(a, c), 0);
      boundary_coordinates_.resize(size_t(wedges_), 0);
      boundary_coordinates_[size_t(a)] |= char(1 << c);
      boundary_coordinates_[size_t(b)] |= char(1 << c);
      if (iso_line_.empty()) {
        iso_line_.resize(size_t(variables_));
        std::iota(iso_line_.begin(), iso_line_.end(), 0);
      }
      iso_line_[size_t(iso_line(uv(a, c)))] = iso_line(uv(b, c));
    }
  }

  void fix_null_space() {
    int32_t w = 0;
    if (!cut_.field.singularities.empty()) {
      const int32_t s = cut_.field.singularities.front().vertex;
      w = int32_t(std::find(cut_.wedge_vertex.begin(), cut_.wedge_vertex.end(), s) -
                  cut_.wedge_vertex.begin());
    }
    for (int c = 0; c < 2; ++c) elim_->add(Row{{uv(w, c), 1.0}}, 0);
  }

  void singularity_quantities() {
    std::vector<char> singular(mesh_.n_vertices(), 0);
    for (const auto& s : cut_.field.singularities) singular[size_t(s.vertex)] = 1;
    for (int32_t w = 0; w < wedges_; ++w)
      if (singular[size_t(cut_.wedge_vertex[size_t(w)])])
        for (int c = 0; c < 2; ++c) add_quantity(uv(w, c), 1);
    out_.integer_quantities = int64_t(quantities_.size());
    is_quantity_.assign(size_t(variables_), 0);
    for (int32_t var : quantities_) is_quantity_[size_t(var)] = 1;
  }

  // An interior singular vertex next to an interface (one ring away: about one quad edge when the
  // triangles are as long as the quads) has its relaxed coordinate across that interface's
  // iso-line less than a unit from it; rounded onto the iso-line, the fan between the two
  // collapses or folds. For every face around a singular wedge and every interface corner of that
  // face whose iso-line is coordinate c (both wedges then share the face's chart), the singular
  // coordinate must stay at least one unit on the side where the relaxed solution has it. Stored
  // both ways, so that whichever of the two is rounded second respects the other. Only −1/4
  // singularities: a +1/4 one next to an interface is a corner of the quad layout, and forcing it
  // a unit inward pushed the interface out and folded (AVM caps).
  void separations() {
    separation_.assign(size_t(variables_), {});
    if (boundary_coordinates_.empty()) return;
    std::vector<char> singular(mesh_.n_vertices(), 0);
    for (const auto& s : cut_.field.singularities)
      if (!s.on_boundary && s.quarter_turns < 0) singular[size_t(s.vertex)] = 1;
    for (auto f : mesh_.faces()) {
      std::array<int32_t, 3> w;
      for (size_t k = 0; k < 3; ++k) w[k] = cut_.corner_wedge[3 * size_t(f.idx()) + k];
      for (int32_t s : w) {
        if (!singular[size_t(cut_.wedge_vertex[size_t(s)])]) continue;
        for (int32_t b : w)
          for (int c = 0; c < 2; ++c) {
            if (b == s || !(boundary_coordinates_[size_t(b)] & (1 << c))) continue;
            const double d = x_[uv(s, c)] - x_[uv(b, c)];
            if (std::abs(d) < 1e-9) continue;
            const int32_t side = d > 0 ? 1 : -1;
            auto add = [&](int32_t var, int32_t other, int32_t sign) {
              auto& list = separation_[size_t(var)];
              if (std::find(list.begin(), list.end(), std::pair(other, sign)) == list.end())
                list.emplace_back(other, sign);
            };
            add(uv(s, c), uv(b, c), side);
            add(iso_line(uv(b, c)), uv(s, c), -side);
          }
      }
    }
  }

  // The integer for variable var nearest to value that keeps var ≥ 1 unit on its side of every
  // determined separation partner (see separations()); `value` rounded if there is none.
  // An interface coordinate looks its partners up by its iso-line: whichever of the line's
  // quantities is rounded first fixes the line.
  double separated_integer(int32_t var, double value) {
    double n = std::round(value);
    if (separation_.empty()) return n;
    auto keep_off = [&](int32_t key) {
      for (const auto& [other, side] : separation_[size_t(key)]) {
        if (!elim_->determined(other)) continue;
        const double o = elim_->constant(other);
        if ((n - o) * side < 1) n = o + side;
      }
    };
    keep_off(var);
    if (!iso_line_.empty() && iso_line(var) != var) keep_off(iso_line(var));
    return n;
  }

  // The representative of the interface iso-line variable var is on (var itself if none).
  int32_t iso_line(int32_t var) {
    if (iso_line_.empty()) return var;
    while (iso_line_[size_t(var)] != var)
      var = iso_line_[size_t(var)] = iso_line_[size_t(iso_line_[size_t(var)])];
    return var;
  }

  // Least squares in the free variables y, x = P y + q: (AP)ᵀ(AP) y = (AP)ᵀ(b − Aq). Through the
  // base factorisation and the Schur complement of the fixings when it applies (fixings_solve),
  // else by the elimination's own normal equations.
  void solve() {
    ++out_.solves;
    Eigen::VectorXd y;
    const std::vector<int32_t>* column = nullptr;
    if (fixings_solve(y)) {
      column = &base_.column;
    } else {
      ++out_.full_solves;
      std::vector<int32_t> free;
      free_columns(*elim_, reduced_column_, free);
      y = normal_equations(*elim_, reduced_column_, int32_t(free.size()), &reduced_ldlt_,
                           reduced_pattern_);
      column = &reduced_column_;
    }
    const auto& el = *elim_;
    x_.resize(variables_);
    for (int32_t i = 0; i < variables_; ++i)
      if (el.is_free(i)) x_[i] = y[(*column)[size_t(i)]];
    for (int32_t i = 0; i < variables_; ++i) {
      if (el.is_free(i)) continue;
      const auto& e = el.expr(i);
      double v = e.constant;
      for (const auto& [j, c] : e.terms) v += c * x_[j];
      x_[i] = v;
    }
  }

  // column[i]: the index of variable i among the free variables of el (in order), −1 if
  // eliminated; `free` lists them.
  void free_columns(const Eliminator& el, std::vector<int32_t>& column,
                    std::vector<int32_t>& free) const {
    column.assign(size_t(variables_), -1);
    free.clear();
    for (int32_t i = 0; i < variables_; ++i)
      if (el.is_free(i)) {
        column[size_t(i)] = int32_t(free.size());
        free.push_back(i);
      }
  }

  // The sparsity pattern of a factorised matrix (compressed columns).
  struct Pattern {
    std::vector<int> outer, inner;
  };

  // Solves the normal equations of the energy over the n free variables of el; keeps the
  // factorisation in `keep` if given (its symbolic analysis is reused when M has `pattern`).
  Eigen::VectorXd normal_equations(
      const Eliminator& el, const std::vector<int32_t>& column, int32_t n,
      Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>>* keep, Pattern& pattern,
      Eigen::VectorXd* keep_rhs = nullptr) const {
    std::vector<Eigen::Triplet<double>> triplets;
    triplets.reserve(3 * energy_.size());
    Eigen::VectorXd b(Eigen::Index(energy_.size()));
    for (size_t r = 0; r < energy_.size(); ++r) {
      const auto& row = energy_[r];
      const double weight = std::sqrt(stiffness_[size_t(row.face)]);
      double rhs = weight * row.rhs;
      for (int k = 0; k < 3; ++k) {
        const int32_t i = row.var[size_t(k)];
        const double a = weight * row.coef[size_t(k)];
        if (column[size_t(i)] >= 0) {
          triplets.emplace_back(int32_t(r), column[size_t(i)], a);
          continue;
        }
        const auto& e = el.expr(i);
        rhs -= a * e.constant;
        for (const auto& [j, c] : e.terms)
          triplets.emplace_back(int32_t(r), column[size_t(j)], a * c);
      }
      b[Eigen::Index(r)] = rhs;
    }
    if (n == 0) return Eigen::VectorXd::Zero(0);
    Eigen::SparseMatrix<double> AP(Eigen::Index(energy_.size()), n);
    AP.setFromTriplets(triplets.begin(), triplets.end());
    const Eigen::SparseMatrix<double> M = AP.transpose() * AP;
    // A free translation that no wedge uses would make M singular; a tiny ridge keeps it SPD
    // and leaves the solution unchanged to round-off.
    const double ridge = 1e-12 * M.diagonal().sum() / n;
    Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>> local;
    auto& ldlt = keep ? *keep : local;
    ldlt.setShift(ridge);
    // The ordering (AMD) and symbolic analysis depend on M's pattern only, which the weights do
    // not change: kept with the factorisation while the pattern is the same.
    const bool same = keep && size_t(M.nonZeros()) == pattern.inner.size() &&
                      std::equal(M.outerIndexPtr(), M.outerIndexPtr() + M.outerSize() + 1,
                                 pattern.outer.begin(), pattern.outer.end()) &&
                      std::equal(M.innerIndexPtr(), M.innerIndexPtr() + M.nonZeros(),
                                 pattern.inner.begin(), pattern.inner.end());
    if (!same) {
      ldlt.analyzePattern(M);
      pattern.outer.assign(M.outerIndexPtr(), M.outerIndexPtr() + M.outerSize() + 1);
      pattern.inner.assign(M.innerIndexPtr(), M.innerIndexPtr() + M.nonZeros());
    }
    ldlt.factorize(M);
    if (ldlt.info() != Eigen::Success)
      throw InternalError("junctions", "parametrisation: the factorisation failed");
    Eigen::VectorXd g = AP.transpose() * b;
    Eigen::VectorXd y = ldlt.solve(g);
    if (keep_rhs) *keep_rhs = std::move(g);
    return y;
  }

  // A fixing's variable as an affine form of the base's free variables (columns).
  struct BaseRow {
    std::vector<std::pair<Eigen::Index, double>> terms;
    double constant = 0;
  };
  // A column of W: indices (ascending) and values of the nonzeros.
  struct SparseColumn {
    std::vector<Eigen::Index> index;
    std::vector<double> value;
  };

  // The rounding's equalities x_v = n_v are few next to the unknowns, and between two stiffenings
  // the energy does not change: its normal equations M y = g over the free variables of the base
  // equalities (transitions, interfaces, null space) are factorised once (M + εI = Pᵀ L D Lᵀ P),
  // and each solve adds the fixings C y = d through their Schur complement
  // S = C M⁻¹ Cᵀ = Wᵀ D⁻¹ W, W = L⁻¹ P Cᵀ: y = M⁻¹ (g − Cᵀ λ), S λ = C M⁻¹ g − d. A fixing's
  // column of W is a forward solve of a one- or few-term right side, nonzero only on its
  // elimination-tree path, so it is cheap and sparse; S's Cholesky factor grows one fixing at a
  // time and keeps its prefix while the fixings' order does. The same minimiser as eliminating the
  // fixings (to round-off), with one back substitution per solve instead of a factorisation.
  // Returns false where it does not apply: the base factorisation is of other weights and fixings
  // were added since (the stiffened re-solves), more than kMaxSchurFixings fixings, or one that is
  // numerically dependent on the others.
  bool fixings_solve(Eigen::VectorXd& y) {
    if (options_.solves != RoundingSolves::kSchurComplement) return false;
    const auto& fixings = elim_->fixings();
    if (!base_.valid) {
      if (!fixings.empty()) return false;
      free_columns(*base_elim_, base_.column, base_.free);
      base_.g = Eigen::VectorXd();
      base_.y0 = normal_equations(*base_elim_, base_.column, int32_t(base_.free.size()),
                                  &base_.ldlt, base_.pattern, &base_.g);
      base_.order.clear();
      base_.pool_index.assign(size_t(variables_), -1);
      base_.c.clear();
      base_.w.clear();
      base_.scratch = Eigen::VectorXd::Zero(Eigen::Index(base_.free.size()));
      base_.valid = true;
    }
    const Eigen::Index n = Eigen::Index(base_.free.size());
    if (n == 0 || int64_t(fixings.size()) > kMaxSchurFixings) return false;
    size_t common = 0;
    while (common < base_.order.size() && common < fixings.size() &&
           base_.order[common] == fixings[common].first)
      ++common;
    base_.order.resize(common);
    for (size_t j = common; j < fixings.size(); ++j) {
      const int32_t var = fixings[j].first;
      if (base_.pool_index[size_t(var)] >= 0) continue;
      base_.pool_index[size_t(var)] = int32_t(base_.c.size());
      base_.c.push_back(base_row(var));
      base_.w.push_back(forward(base_.c.back()));
    }
    const Eigen::VectorXd& D = base_.ldlt.vectorD();
    Eigen::VectorXd& spread = base_.scratch;  // D⁻¹ w_j, dense, while S's new row is computed
    auto dot = [&](const SparseColumn& a) {
      double sum = 0;
      for (size_t i = 0; i < a.index.size(); ++i) sum += a.value[i] * spread[a.index[i]];
      return sum;
    };
    for (size_t j = common; j < fixings.size(); ++j) {  // grow the Cholesky factor of S
      const SparseColumn& wj = base_.w[size_t(base_.pool_index[size_t(fixings[j].first)])];
      const Eigen::Index m = Eigen::Index(j);
      if (base_.L.rows() <= m) {
        const Eigen::Index size = std::min<Eigen::Index>(2 * m + 16, kMaxSchurFixings);
        base_.L.conservativeResize(size, size);
      }
      for (size_t i = 0; i < wj.index.size(); ++i)
        spread[wj.index[i]] = wj.value[i] / D[wj.index[i]];
      Eigen::VectorXd s(m);
      for (size_t i = 0; i < j; ++i)
        s[Eigen::Index(i)] = dot(base_.w[size_t(base_.pool_index[size_t(base_.order[i])])]);
      const double diagonal = dot(wj);
      for (Eigen::Index i : wj.index) spread[i] = 0;
      if (m > 0) {
        base_.L.topLeftCorner(m, m).triangularView<Eigen::Lower>().solveInPlace(s);
        base_.L.block(m, 0, 1, m) = s.transpose();
      }
      const double pivot = diagonal - s.squaredNorm();
      if (!(pivot > 1e-10 * diagonal)) return false;
      base_.L(m, m) = std::sqrt(pivot);
      base_.order.push_back(fixings[j].first);
    }
    const Eigen::Index k = Eigen::Index(fixings.size());
    if (k == 0) {
      y = base_.y0;
      return true;
    }
    Eigen::VectorXd lambda(k);
    for (Eigen::Index i = 0; i < k; ++i) {
      const BaseRow& c = base_.c[size_t(base_.pool_index[size_t(fixings[size_t(i)].first)])];
      double r = c.constant - fixings[size_t(i)].second;
      for (const auto& [col, a] : c.terms) r += a * base_.y0[col];
      lambda[i] = r;
    }
    const auto L = base_.L.topLeftCorner(k, k).triangularView<Eigen::Lower>();
    L.solveInPlace(lambda);
    L.transpose().solveInPlace(lambda);
    Eigen::VectorXd rhs = base_.g;
    for (Eigen::Index i = 0; i < k; ++i)
      for (const auto& [col, a] :
           base_.c[size_t(base_.pool_index[size_t(fixings[size_t(i)].first)])].terms)
        rhs[col] -= a * lambda[i];
    y = base_.ldlt.solve(rhs);
    return true;
  }

  // L⁻¹ P cᵀ for the base factorisation: a forward substitution that skips the zero entries, so
  // it touches only the elimination-tree paths of c's terms.
  SparseColumn forward(const BaseRow& c) {
    const Eigen::Index n = base_.scratch.size();
    Eigen::VectorXd& t = base_.scratch;
    const auto& P = base_.ldlt.permutationP().indices();
    Eigen::Index first = n;
    for (const auto& [col, a] : c.terms) {
      const Eigen::Index r = P.size() > 0 ? Eigen::Index(P[col]) : col;
      t[r] += a;
      first = std::min(first, r);
    }
    const auto& L = base_.ldlt.matrixL().nestedExpression();  // strictly lower, unit diagonal
    SparseColumn w;
    for (Eigen::Index j = first; j < n; ++j) {
      const double tj = t[j];
      if (tj == 0) continue;
      t[j] = 0;
      w.index.push_back(j);
      w.value.push_back(tj);
      for (Eigen::SparseMatrix<double>::InnerIterator it(L, j); it; ++it)
        t[it.index()] -= it.value() * tj;
    }
    return w;
  }

  BaseRow base_row(int32_t var) const {
    BaseRow out;
    if (base_.column[size_t(var)] >= 0) {
      out.terms.emplace_back(base_.column[size_t(var)], 1.0);
      return out;
    }
    const auto& e = base_elim_->expr(var);
    out.constant = e.constant;
    for (const auto& [j, a] : e.terms) out.terms.emplace_back(base_.column[size_t(j)], a);
    return out;
  }

  double energy() const {
    double s = 0;
    for (const auto& row : energy_) {
      double r = -row.rhs;
      for (int k = 0; k < 3; ++k) r += row.coef[size_t(k)] * x_[row.var[size_t(k)]];
      s += r * r;
    }
    const double h = options_.target_edge_length;
    return s / (h * h);
  }

  // Per face, the weight is multiplied by 1 + d_f, d_f = (‖h∇u − X‖² + ‖h∇v − X^⊥‖²)^½ of the
  // current solution: distorted (and folded, d_f ≥ √2) faces grow stiffer, so the next rounding
  // pass spreads the integer shifts over their neighbourhood instead. (An additive update, as in
  // libigl's MIQ, left folds on the phantom's junctions that the multiplicative one removes.)
  void stiffen() {
    std::vector<double> squared(mesh_.n_faces(), 0.0), area(mesh_.n_faces(), 0.0);
    for (const auto& row : energy_) {
      double r = -row.rhs;
      for (int k = 0; k < 3; ++k) r += row.coef[size_t(k)] * x_[row.var[size_t(k)]];
      squared[size_t(row.face)] += r * r;
      if (row.rhs > 0) area[size_t(row.face)] = row.rhs * row.rhs / 2;  // two rows carry √A
    }
    for (size_t f = 0; f < stiffness_.size(); ++f)
      stiffness_[f] *= 1 + std::sqrt(squared[f] / (2 * area[f]));
    base_.valid = false;
  }

  // Faces whose (u, v) triangle has signed area ≤ 0 in the current solution.
  int64_t flips() const {
    int64_t n = 0;
    for (size_t f = 0; f < mesh_.n_faces(); ++f) {
      std::array<Vector2d, 3> p;
      for (size_t k = 0; k < 3; ++k) {
        const int32_t w = cut_.corner_wedge[3 * f + k];
        p[k] = {x_[uv(w, 0)], x_[uv(w, 1)]};
      }
      const Vector2d a = p[1] - p[0], b = p[2] - p[0];
      n += a.x() * b.y() - a.y() * b.x() <= 0;
    }
    return n;
  }

  // Greedy rounding in batches (the "multiple rounding" of CoMISo's MISolver): after each solve,
  // every undetermined quantity of the lowest class left whose value is within kBatchDistance of
  // an integer is rounded, nearest first, with the equalities updated after each one; then one
  // solve. At least the nearest quantity is rounded per solve; after kMaxSolves solves of a pass
  // the rest of each class is rounded at once. Quantities that the fixed ones determine are
  // skipped. A rounding that leaves an already-determined quantity at a fraction (a half-integer
  // singularity through det(I − R^r) = 2) takes the other neighbouring integer when that creates
  // none.
  void batched_rounding(const std::array<int32_t, 3>& rank) {
    std::vector<char> done(quantities_.size(), 0);
    for (int32_t pass_solves = 0;; ++pass_solves) {
      int32_t cls = -1;  // the class of the lowest rank with an undetermined quantity
      for (size_t q = 0; q < quantities_.size(); ++q) {
        if (done[q]) continue;
        if (elim_->determined(quantities_[q])) {
          done[q] = 1;
          continue;
        }
        if (cls < 0 || rank[size_t(priority_[q])] < rank[size_t(cls)]) cls = priority_[q];
      }
      if (cls < 0) break;
      std::vector<std::pair<double, int32_t>> candidates;  // (distance to an integer, quantity)
      for (size_t q = 0; q < quantities_.size(); ++q) {
        if (done[q] || priority_[q] != cls) continue;
        const double v = elim_->value(quantities_[q], x_);
        candidates.emplace_back(std::abs(v - std::round(v)), int32_t(q));
      }
      std::sort(candidates.begin(), candidates.end());
      const bool all = pass_solves >= max_pass_solves_;
      int64_t fractional = implied_fractions();
      // A lone rounding (nothing else within kBatchDistance) that adds folds is tried at the
      // other neighbouring integer too, as in the one-at-a-time greedy rounding.
      const bool lone = !all && (candidates.size() == 1 || candidates[1].first > kBatchDistance);
      const int64_t folds_before = lone ? flips() : 0;
      std::optional<Eliminator> before;
      Eigen::VectorXd x_before;
      if (lone) {
        before = *elim_;
        x_before = x_;
      }
      int32_t batch = 0;
      for (const auto& [distance, q] : candidates) {
        if (batch > 0 && !all && distance > kBatchDistance) break;
        done[size_t(q)] = 1;
        if (elim_->determined(quantities_[size_t(q)])) continue;
        fractional = round_quantity(q, fractional);
        ++batch;
      }
      solve();
      if (lone && batch == 1 && flips() > folds_before)
        try_other_integer(candidates[0].second, std::move(*before), std::move(x_before));
      if (spdlog::should_log(spdlog::level::debug))
        spdlog::debug("junctions: rounded {} quantities of class {} in one solve, energy {:.4g}, "
                      "{} folded, {} fractional",
                      batch, cls, energy(), flips(), fractional);
    }
  }

  // The lone rounding of quantity q (from the state `before`, x_before) folded triangles: the
  // other neighbouring integer is solved for too and the better of the two kept (fewer fractional
  // quantities, then fewer folds, then lower energy).
  void try_other_integer(int32_t q, Eliminator before, Eigen::VectorXd x_before) {
    const int32_t var = quantities_[size_t(q)];
    const double value = before.value(var, x_before);
    const double chosen = elim_->constant(var);
    const double nearest = std::round(value);
    // A rounding kept off an interface (separated_integer) is not undone.
    if (chosen != nearest && chosen == separated_integer(var, value)) return;
    const double other = chosen != nearest ? nearest : value >= nearest ? nearest + 1 : nearest - 1;
    const auto score = [&] { return std::tuple(implied_fractions(), flips(), energy()); };
    const auto first = score();
    Eliminator first_elim = std::move(*elim_);
    Eigen::VectorXd first_x = std::move(x_);
    elim_ = std::move(before);
    x_ = std::move(x_before);
    elim_->fix(var, other);
    solve();
    if (score() < first) return;
    elim_ = std::move(first_elim);
    x_ = std::move(first_x);
  }

  // Fixes quantity q to the integer nearest to its current value (the free variables at x_, the
  // equalities so far), or to the other neighbouring integer if that leaves fewer implied
  // quantities fractional. Returns the number of fractional implied quantities after.
  int64_t round_quantity(int32_t q, int64_t fractional_before) {
    const int32_t var = quantities_[size_t(q)];
    const double value = elim_->value(var, x_);
    const double nearest = separated_integer(var, value);
    elim_->fix(var, nearest);
    ++out_.rounded;
    const int64_t fractional = touched_fractions();
    if (fractional == 0 || nearest != std::round(value)) return fractional_before;
    const double step = value >= nearest ? 1.0 : -1.0;
    elim_->shift_last(step);
    const int64_t other = touched_fractions();
    if (other < fractional) return fractional_before + other;
    elim_->shift_last(-step);
    spdlog::debug("junctions: rounding quantity {} (class {}, {:.3f}) leaves {} implied "
                  "quantities fractional",
                  q, priority_[size_t(q)], value, fractional);
    return fractional_before + fractional;
  }

  // Integer quantities that the last elimination determined at a fraction (O(touched), not
  // O(quantities): the greedy loop calls this once or twice per rounded quantity).
  int64_t touched_fractions() const {
    int64_t n = 0;
    elim_->for_touched([&](int32_t i) {
      if (!is_quantity_[size_t(i)] || !elim_->determined(i)) return;
      const double c = elim_->constant(i);
      n += std::abs(c - std::round(c)) > 1e-6;
    });
    return n;
  }

  // Integer quantities that the equalities fixed so far determine completely but at a value that
  // is not an integer (e.g. a singularity at a half-integer point, implied through
  // t = (I − R^r)·x_s, det 2, by translations or interface iso-values).
  int64_t implied_fractions() const {
    int64_t n = 0;
    for (int32_t var : quantities_)
      if (elim_->determined(var)) {
        const double c = elim_->constant(var);
        n += std::abs(c - std::round(c)) > 1e-6;
      }
    return n;
  }

  static constexpr double kBatchDistance = 0.2;  // quantities this close to an integer are
                                                  // rounded together, in one solve
  static constexpr int32_t kMaxSolves = 12;       // solves per rounding pass before the rest of
                                                  // each class is rounded at once
  static constexpr int32_t kFixedStiffening = 5;  // stiffened re-solves with the integers kept,
                                                  // per rounding pass
  static constexpr int64_t kMaxTotalSolves = 150;  // no further rounding pass after this many
                                                   // solves (bounds a patch that keeps folding)
  // The solve budget scales with the patch: at most kSolveWork / faces solves in all (one solve
  // costs ~ faces), within [8, kMaxTotalSolves]; a pass rounds the rest at once after a third of
  // that (≤ kMaxSolves). A 5k-face patch keeps the full budget, a 50k-face one gets 15 solves.
  static constexpr double kSolveWork = 750000;
  int64_t max_solves_ = kMaxTotalSolves;
  int32_t max_pass_solves_ = kMaxSolves;

  void write_result() {
    out_.energy = energy();
    out_.wedge_uv.resize(size_t(wedges_));
    for (int32_t w = 0; w < wedges_; ++w) out_.wedge_uv[size_t(w)] = {x_[uv(w, 0)], x_[uv(w, 1)]};
    out_.corner_uv.resize(cut_.corner_wedge.size());
    for (size_t c = 0; c < cut_.corner_wedge.size(); ++c)
      out_.corner_uv[c] = out_.wedge_uv[size_t(cut_.corner_wedge[c])];
    for (size_t i = 0; i < out_.transitions.size(); ++i) {
      const int32_t t = 2 * wedges_ + 2 * int32_t(i);
      out_.transitions[i].translation = {x_[t], x_[t + 1]};
    }
    out_.flipped_faces = flips();
    for (const auto& [row, rhs] : equalities_)
      out_.max_constraint_residual =
          std::max(out_.max_constraint_residual, std::abs(evaluate(row, x_) - rhs));
  }

  const TriMesh& mesh_;
  const CrossField& field_;
  const CutGraph& cut_;
  const ParametrisationOptions& options_;
  Parametrisation out_;
  int32_t wedges_ = 0, variables_ = 0;
  std::optional<Eliminator> elim_;
  std::vector<EnergyRow> energy_;
  std::vector<std::pair<Row, double>> equalities_;  // transitions and boundary iso-lines
  std::vector<int32_t> quantities_;                 // variables that must be integers
  std::vector<int32_t> priority_;                   // per quantity: rounding class, 0 first
  std::vector<char> is_quantity_;                   // per variable: 1 if it must be an integer
  std::vector<char> boundary_coordinates_;  // per wedge: bit c set if an interface fixes coord c
  std::vector<int32_t> iso_line_;  // per variable: union-find of the interface coordinates that
                                   // are equal along a chain of boundary edges
  // Per variable: (partner, side): the variable must be an integer ≥ 1 unit from the partner on
  // that side ((x − partner)·side ≥ 1); singular coordinates beside interface iso-lines.
  std::vector<std::vector<std::pair<int32_t, int32_t>>> separation_;
  Eigen::VectorXd x_;
  std::vector<double> stiffness_;  // #F, the weight of each face's energy (MIQ's stiffening)
  // The base of fixings_solve(): the energy's normal equations over the free variables of the
  // base equalities, factorised for the current stiffness, and the fixings seen since.
  struct Base {
    bool valid = false;  // factorised for the current stiffness_
    std::vector<int32_t> column, free;  // variable → column (−1 if eliminated); the columns
    Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>> ldlt;
    Pattern pattern;                     // of the matrix ldlt analysed
    Eigen::VectorXd g, y0;               // the right side, the solution without fixings
    std::vector<int32_t> pool_index;     // variable → its row in c and column in w, −1 if none
    std::vector<BaseRow> c;              // the fixings' rows
    std::vector<SparseColumn> w;         // L⁻¹ P cᵀ per row of c
    Eigen::VectorXd scratch;             // zero between uses
    std::vector<int32_t> order;          // the fixings factorised in L, in order
    Eigen::MatrixXd L;                   // lower Cholesky factor of S over `order` (top left)
  } base_;
  const Eliminator* base_elim_ = nullptr;  // the base equalities (run()'s `equalities`)
  std::vector<int32_t> reduced_column_;    // scratch of the full solve
  Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>> reduced_ldlt_;  // the full solve's, kept
  Pattern reduced_pattern_;  // for its analysis (the stiffened re-solves share one pattern)
  // Fixings fixings_solve() handles (S is dense: 1500² doubles, 18 MB); beyond, the full solve.
  static constexpr int64_t kMaxSchurFixings = 1500;
};

}  // namespace

Parametrisation parametrise(const TriMesh& patch, const CrossField& field, const CutGraph& cut,
                            const ParametrisationOptions& options) {
  return Parametriser(patch, field, cut, options).run();
}

}  // namespace angiomesh::junctions
