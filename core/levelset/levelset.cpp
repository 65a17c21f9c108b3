#include "angiomesh/levelset/levelset.h"

#include "angiomesh/util/error.h"
#include "angiomesh/util/huge_pages.h"
#include "angiomesh/util/zeroed_array.h"

#include <spdlog/spdlog.h>
#include <algorithm>
#include <array>
#include <bit>
#include <chrono>
#include <cmath>
#include <functional>
#include <limits>
#include <numeric>
#include <sstream>

namespace angiomesh::levelset {
namespace {

constexpr const char* kStage = "levelset";
constexpr int kLink = 14;
constexpr float kInf = std::numeric_limits<float>::infinity();

// Link of a vertex in the Freudenthal triangulation: 14 neighbours; two of them are joined by a
// link edge when their difference is itself a neighbour offset (the triangulation is a flag
// complex, so this is exactly the 1-skeleton of the link, a triangulated 2-sphere).
struct LinkTables {
  std::array<Eigen::Vector3i, kLink> offsets;
  std::array<uint16_t, kLink> adjacency{};           // bit b set in adjacency[a]: a ~ b
  std::vector<uint8_t> inside_components;            // per 14-bit mask
  std::vector<uint8_t> outside_components;
  std::vector<std::array<uint8_t, kLink>> component; // per mask: component id of each inside bit

  LinkTables() {
    int n = 0;
    for (int s : {1, -1})
      for (const auto& d : {Eigen::Vector3i(1, 0, 0), Eigen::Vector3i(0, 1, 0),
                            Eigen::Vector3i(0, 0, 1), Eigen::Vector3i(1, 1, 0),
                            Eigen::Vector3i(1, 0, 1), Eigen::Vector3i(0, 1, 1),
                            Eigen::Vector3i(1, 1, 1)})
        offsets[n++] = s * d;
    for (int a = 0; a < kLink; ++a)
      for (int b = 0; b < kLink; ++b)
        for (int c = 0; c < kLink; ++c)
          if (a != b && offsets[b] - offsets[a] == offsets[c]) adjacency[a] |= uint16_t(1u << b);
    const int masks = 1 << kLink;
    inside_components.resize(masks);
    outside_components.resize(masks);
    component.resize(masks);
    for (int m = 0; m < masks; ++m) {
      std::array<uint8_t, kLink> comp{};
      inside_components[m] = count_components(uint16_t(m), &comp);
      outside_components[m] = count_components(uint16_t(~m & (masks - 1)), nullptr);
      component[m] = comp;
    }
  }

  uint8_t count_components(uint16_t set, std::array<uint8_t, kLink>* comp) const {
    uint16_t unseen = set;
    uint8_t count = 0;
    while (unseen) {
      uint16_t frontier = uint16_t(unseen & -unseen);
      uint16_t reached = 0;
      while (frontier) {
        reached |= frontier;
        uint16_t next = 0;
        for (int b = 0; b < kLink; ++b)
          if (frontier & (1u << b)) next |= adjacency[b];
        frontier = uint16_t(next & set & ~reached);
      }
      if (comp)
        for (int b = 0; b < kLink; ++b)
          if (reached & (1u << b)) (*comp)[b] = count;
      unseen = uint16_t(unseen & ~reached);
      ++count;
    }
    return count;
  }
};

const LinkTables& link_tables() {
  static const LinkTables tables;
  return tables;
}

// Priority queue on 64-bit keys: a radix heap (Ahuja et al. 1990), amortised O(log C) with a few
// sequential vector pushes instead of a binary heap's scattered swaps. Keys are
// (arrival-time float bits << 33 | voxel index), so pops come in arrival order with ties broken by
// voxel index. Two additions:
// - Look-ahead: right after a pop the next minimum is brought to the front, so the march can
//   prefetch the cell of the voxel it conquers next while it conquers this one (that pop is a
//   cache miss otherwise: the front is wider than the caches).
// - Keys below the radix part's base (the look-ahead minimum) wait in a small binary heap. Besides
//   the look-ahead this takes the keys the march pushes *below the last pop*: a voxel conquered on
//   a retry keeps its earlier arrival time, so its neighbours can arrive before the front. A bare
//   radix heap files such keys into a wrong bucket and pops them out of order; here every pop is
//   the smallest key present.
class MonotoneQueue {
 public:
  bool empty() const { return size_ == 0; }
  uint64_t current() const { return current_; }  // the key popped last
  // The key pop() returns next, if nothing smaller is pushed before. Precondition: !empty().
  uint64_t peek() {
    refill();
    uint64_t key = buckets_[0].empty() ? ~uint64_t{0} : buckets_[0].back();
    return early_.empty() ? key : std::min(key, early_.front());
  }
  void push(uint64_t key) {
    if (key < last_) {
      early_.push_back(key);
      std::push_heap(early_.begin(), early_.end(), std::greater<>());
    } else {
      buckets_[bucket(key)].push_back(key);
    }
    ++size_;
  }
  uint64_t pop() {
    refill();
    uint64_t key;
    if (!early_.empty() && (buckets_[0].empty() || early_.front() < buckets_[0].back())) {
      std::pop_heap(early_.begin(), early_.end(), std::greater<>());
      key = early_.back();
      early_.pop_back();
    } else {
      key = buckets_[0].back();
      buckets_[0].pop_back();
    }
    --size_;
    current_ = key;
    return key;
  }

 private:
  // Moves the smallest key of the radix part into bucket 0 (which holds keys equal to last_).
  void refill() {
    if (!buckets_[0].empty() || size_ == early_.size()) return;
    size_t b = 1;
    while (buckets_[b].empty()) ++b;
    last_ = *std::min_element(buckets_[b].begin(), buckets_[b].end());
    for (uint64_t key : buckets_[b]) buckets_[bucket(key)].push_back(key);
    buckets_[b].clear();
  }
  size_t bucket(uint64_t key) const {
    return key == last_ ? 0 : size_t(64 - std::countl_zero(key ^ last_));
  }
  std::array<std::vector<uint64_t>, 65> buckets_;
  std::vector<uint64_t> early_;  // min-heap of the keys below last_
  uint64_t last_ = 0;
  uint64_t current_ = 0;
  size_t size_ = 0;
};

constexpr int kIndexBits = 33;
constexpr uint64_t kIndexMask = (uint64_t{1} << kIndexBits) - 1;
uint64_t make_key(uint32_t eta_bits, int64_t index) {
  return (uint64_t{eta_bits} << kIndexBits) | uint64_t(index);
}
uint32_t float_bits(float eta) { return std::bit_cast<uint32_t>(eta); }  // monotone for eta >= 0

class UnionFind {
 public:
  int add() {
    parent_.push_back(static_cast<int>(parent_.size()));
    return parent_.back();
  }
  int find(int a) {
    while (parent_[a] != a) a = parent_[a] = parent_[parent_[a]];
    return a;
  }
  void unite(int a, int b) { parent_[find(a)] = find(b); }
  int size() const { return static_cast<int>(parent_.size()); }

 private:
  std::vector<int> parent_;
};

// A volume-sized std::vector filled with `value`, on huge pages (reserve maps fresh, untouched
// memory; the advice applies before the fill faults it in).
template <class T>
std::vector<T> filled_vector(size_t count, T value) {
  std::vector<T> v;
  v.reserve(count);
  advise_huge_pages(v.data(), count * sizeof(T));
  v.assign(count, value);
  return v;
}

// Exact n / d for n < 2^33 and 1 < d < 2^31 by one multiply-high with ceil(2^64 / d)
// (Granlund–Montgomery): the march needs voxel coordinates at every pop, and this saves two
// 64-bit hardware divisions there. The volume has at least 3 voxels per axis and < 2^33 voxels.
class Divider {
 public:
  Divider() = default;
  explicit Divider(uint64_t d) : magic_(~uint64_t{0} / d + 1) {}
  uint64_t operator()(uint64_t n) const {
    __extension__ using Wide = unsigned __int128;
    return uint64_t((Wide(n) * magic_) >> 64);
  }

 private:
  uint64_t magic_ = 0;
};

// The march of paper §2.1 on the Freudenthal triangulation; see levelset.h. It works in the result
// arrays themselves: η in `arrival` (+inf: not reached) and the voxel state in `inside` (free,
// front, conquered, blocked; turned into 0/1 at the end). Fresh memory is expensive on the virtual
// machines this runs on (faulting in a 2 MiB huge page costs several times writing it once it is
// mapped), so the march keeps no volume-sized array of its own: 8 bytes per voxel fewer to fault.
// Labels (1-based, 0 = none) are kept per conquered voxel only when there are several seeds; with
// one seed every conquered voxel has label 1.
class Marcher {
 public:
  Marcher(const Volume& volume, const Options& options, const StageContext& context)
      : v_(volume), f_(volume.data.data()), o_(options), ctx_(context), tables_(link_tables()) {
    const auto& d = v_.dims;
    stride_ = {1, d[0], d[0] * d[1]};
    div_i_ = Divider(uint64_t(d[0]));
    div_j_ = Divider(uint64_t(d[1]));
    const double mean_spacing = v_.spacing.mean();
    for (int n = 0; n < kLink; ++n) {
      const auto& off = tables_.offsets[n];
      step_[n] = off.x() * stride_[0] + off.y() * stride_[1] + off.z() * stride_[2];
      const Eigen::Vector3d delta = off.cast<double>().cwiseProduct(v_.spacing);
      length_[n] = delta.norm();
      unit_[n] = delta / length_[n];
      // Central difference (f(y + e_a) − f(y − e_a)) / (2 h_a) · mean spacing, dotted with the
      // step's direction: one weight per axis.
      for (int a = 0; a < 3; ++a) weight_[n][a] = unit_[n][a] * mean_spacing / (2 * v_.spacing[a]);
    }
    mean_spacing_ = mean_spacing;
    for (int n = 0; n < kLink; ++n) min_step_cost_[n] = o_.cost_min * length_[n];
    uf_.add();  // label 0: none
  }

  Result run(const std::vector<Eigen::Vector3i>& seeds) {
    const auto start = std::chrono::steady_clock::now();
    const size_t count = static_cast<size_t>(v_.voxel_count());
    state_ = filled_vector<uint8_t>(count, kFree);
    eta_ = filled_vector<float>(count, kInf);
    for (const auto& s : seeds) {
      const int64_t idx = v_.index(s.x(), s.y(), s.z());
      if (state_[idx] != kFree) continue;
      state_[idx] = kFront;
      eta_[idx] = 0.f;
      touched_.push_back(idx);
      is_seed_.push_back(idx);
      heap_.push(make_key(0, idx));
    }
    std::sort(is_seed_.begin(), is_seed_.end());
    if (is_seed_.size() > 1) labels_ = ZeroedArray<uint32_t>(count);
    march();
    Result r = finish(seeds);
    r.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    return r;
  }

 private:
  static constexpr uint8_t kFree = uint8_t(VoxelState::kFree);
  static constexpr uint8_t kFront = uint8_t(VoxelState::kFront);
  static constexpr uint8_t kConquered = uint8_t(VoxelState::kConquered);
  static constexpr uint8_t kBlocked = uint8_t(VoxelState::kBlocked);

  // The label of a conquered voxel.
  int label(int64_t idx) const { return labels_.size() ? int(labels_[idx]) : 1; }

  // Where a voxel lies relative to the volume border.
  enum class Place { kBorder, kNearBorder, kDeep };
  Place place(int64_t idx) const {
    const auto& d = v_.dims;
    const uint64_t row = div_i_(uint64_t(idx));
    const int64_t i = idx - int64_t(row) * d[0];
    const uint64_t slab = div_j_(row);
    const int64_t j = int64_t(row - slab * uint64_t(d[1])), k = int64_t(slab);
    auto margin = [](int64_t c, int64_t n) { return std::min(c, n - 1 - c); };
    const int64_t m = std::min({margin(i, d[0]), margin(j, d[1]), margin(k, d[2])});
    return m == 0 ? Place::kBorder : m == 1 ? Place::kNearBorder : Place::kDeep;
  }

  // cost(x,y) of paper §2.1 for the step from x to y = x + offset n, clamped, times the length.
  // `deep`: y lies off the volume border, so all six central differences exist.
  double step_cost(int64_t y, int n, bool deep) const {
    const float* f = f_ + y;
    double dot = 0;
    if (deep) {
      for (int a = 0; a < 3; ++a)
        dot += (double(f[stride_[a]]) - double(f[-stride_[a]])) * weight_[n][a];
    } else {
      dot = border_gradient_dot(y, n);
    }
    const double one_minus = 1.0 - double(f[0]);
    return std::max(one_minus * one_minus + dot, o_.cost_min) * length_[n];
  }

  // ∇f(y) · unit_n where y may lie on the border: one-sided (or no) differences there.
  double border_gradient_dot(int64_t y, int n) const {
    const auto& d = v_.dims;
    const std::array<int64_t, 3> c{y % d[0], (y / d[0]) % d[1], y / (d[0] * d[1])};
    double dot = 0;
    for (int a = 0; a < 3; ++a) {
      const int64_t lo = c[a] > 0 ? y - stride_[a] : y;
      const int64_t hi = c[a] < d[a] - 1 ? y + stride_[a] : y;
      const double h = double((c[a] < d[a] - 1) + (c[a] > 0)) * v_.spacing[a];
      const double gradient = h > 0 ? (double(f_[hi]) - double(f_[lo])) / h * mean_spacing_ : 0.0;
      dot += gradient * unit_[n][a];
    }
    return dot;
  }

  // The voxel conquered next is a cache miss (the front is wider than the caches): ask for its
  // state and arrival time while this one is processed. Its neighbours' are fetched in parallel.
  void prefetch(int64_t idx) const {
    __builtin_prefetch(state_.data() + idx);
    __builtin_prefetch(eta_.data() + idx);
  }

  uint16_t conquered_mask(int64_t idx) const {
    uint16_t mask = 0;
    for (int n = 0; n < kLink; ++n)
      mask |= uint16_t(uint16_t(state_[idx + step_[n]] == kConquered) << n);
    return mask;
  }

  // Decides whether conquering idx keeps every component of the object contractible. Returns the
  // label to give it, or 0 when it must be blocked. Joins labels when distinct fronts merge.
  int admit(int64_t idx) {
    const uint16_t mask = conquered_mask(idx);
    if (mask == 0) {
      if (std::binary_search(is_seed_.begin(), is_seed_.end(), idx)) return uf_.add();
      return 0;
    }
    if (tables_.outside_components[mask] != 1) return 0;
    const int pieces = tables_.inside_components[mask];
    if (pieces == 1) return label(idx + step_[std::countr_zero(mask)]);
    // Several local pieces: allowed only if each belongs to a different front (seed component).
    std::array<int, kLink> root_of_piece;
    root_of_piece.fill(-1);
    const auto& comp = tables_.component[mask];
    for (int n = 0; n < kLink; ++n) {
      if (!(mask & (1u << n))) continue;
      const int root = uf_.find(label(idx + step_[n]));
      if (root_of_piece[comp[n]] == -1) root_of_piece[comp[n]] = root;
    }
    for (int a = 0; a < pieces; ++a)
      for (int b = a + 1; b < pieces; ++b)
        if (root_of_piece[a] == root_of_piece[b]) return 0;  // a handle
    for (int a = 1; a < pieces; ++a) {
      uf_.unite(root_of_piece[a], root_of_piece[0]);
      merge_log_.push_back({sequence_.size(), root_of_piece[a], root_of_piece[0]});
    }
    ++merges_;
    return uf_.find(root_of_piece[0]);
  }

  void conquer(int64_t idx, int label, bool deep) {
    state_[idx] = kConquered;
    if (labels_.size()) labels_[idx] = uint32_t(label);
    const float eta = eta_[idx];
    sequence_.push_back(idx);
    bright_count_ += f_[idx] >= o_.iso_intensity;
    for (int n = 0; n < kLink; ++n) {
      const int64_t y = idx + step_[n];
      const uint8_t s = state_[y];
      if (s == kConquered) continue;
      // The step costs at least cost_min · length: when even that cannot lower η(y), skip the
      // cost (and its seven intensity reads). The bound rounds as the cost does, so the outcome
      // is the same as computing it.
      if (s == kFree || static_cast<float>(eta + min_step_cost_[n]) < eta_[y]) {
        const float candidate = static_cast<float>(eta + step_cost(y, n, deep));
        if (s == kFree) {
          touched_.push_back(y);
          eta_[y] = candidate;
          state_[y] = kFront;
          heap_.push(make_key(float_bits(candidate), y));
          continue;
        }
        if (candidate < eta_[y]) {
          eta_[y] = candidate;
          state_[y] = kFront;
          heap_.push(make_key(float_bits(candidate), y));
          continue;
        }
      }
      if (s == kBlocked) {
        // Retry now: the neighbourhood changed. The key must not precede the last pop.
        state_[y] = kFront;
        const uint32_t now = uint32_t(heap_.current() >> kIndexBits);
        uint64_t key = make_key(std::max(now, float_bits(eta_[y])), y);
        if (key < heap_.current()) key = make_key(now + 1, y);
        heap_.push(key);
      }
    }
  }

  void march() {
    const int64_t total = v_.voxel_count();
    const auto cap = static_cast<int64_t>(o_.max_conquered_fraction * double(total));
    int64_t best_score = 0;
    int64_t best_bright = 0;
    size_t best_count = 0;
    double front = 0;
    while (!heap_.empty()) {
      const uint64_t key = heap_.pop();
      const int64_t idx = int64_t(key & kIndexMask);
      front = double(std::bit_cast<float>(uint32_t(key >> kIndexBits)));
      ++popped_;
      if ((popped_ & 0xFFF) == 0) {
        ctx_.cancel.throw_if_cancelled(kStage);
        const double fraction =
            o_.level ? std::min(1.0, front / *o_.level)
                     : std::min(1.0, double(sequence_.size()) / std::max<double>(1, cap));
        ctx_.progress(fraction, "fast marching");
      }
      if (!heap_.empty()) prefetch(int64_t(heap_.peek() & kIndexMask));
      if (state_[idx] == kConquered) continue;  // stale entry
      if (o_.level && front > *o_.level) break;
      const Place where = place(idx);
      if (where == Place::kBorder) continue;  // the object never touches the volume border
      const int label = admit(idx);
      if (label == 0) {
        state_[idx] = kBlocked;
        continue;
      }
      conquer(idx, label, where == Place::kDeep);
      if (o_.level) continue;
      // Growth curve (see levelset.h): score = dark conquered − bright conquered.
      const auto count = static_cast<int64_t>(sequence_.size());
      const int64_t score = (count - bright_count_) - bright_count_;
      if (score < best_score || best_count == 0) {
        best_score = score;
        best_count = sequence_.size();
        best_bright = bright_count_;
        best_front_ = front;
      }
      // Past the minimum by half the vessel volume found so far: the front is in background.
      const int64_t rise = std::max<int64_t>(2000, best_bright / 2);
      if (score - best_score > rise || count >= cap) break;
    }
    keep_ = o_.level ? sequence_.size() : best_count;
  }

  Result finish(const std::vector<Eigen::Vector3i>& seeds) {
    Result r;
    r.seeds = seeds;
    r.level_automatic = !o_.level.has_value();
    r.popped = popped_;
    r.merges = merges_;
    if (keep_ == 0) throw InvalidInput(kStage, "no vessel found: the front never left the seeds");
    r.level = o_.level ? *o_.level : best_front_;
    // Components among the kept voxels: replay only the merges that happened before the cut-off
    // of the growth curve, keep the largest component (the main tree), report the others.
    UnionFind kept;
    for (int n = 0; n < uf_.size(); ++n) kept.add();
    for (const auto& m : merge_log_)
      if (m.position < keep_) kept.unite(m.a, m.b);
    std::vector<int64_t> size_by_root(size_t(uf_.size()), 0);
    std::vector<int> roots;
    for (size_t s = 0; s < keep_; ++s) {
      const int root = kept.find(label(sequence_[s]));
      if (size_by_root[root]++ == 0) roots.push_back(root);
    }
    int main_root = roots.front();
    for (int root : roots)
      if (size_by_root[root] > size_by_root[main_root]) main_root = root;
    r.components = static_cast<int64_t>(roots.size());
    if (roots.size() > 1)
      spdlog::warn("levelset: {} separate fronts; keeping the largest ({} voxels)", roots.size(),
                   size_by_root[main_root]);
    // The state array becomes `inside`: only the voxels the front reached hold a state.
    for (const int64_t idx : touched_) state_[idx] = 0;
    for (size_t s = 0; s < keep_; ++s)
      if (kept.find(label(sequence_[s])) == main_root) {
        state_[sequence_[s]] = 1;
        ++r.conquered;
      }
    r.inside = std::move(state_);
    r.arrival = std::move(eta_);  // η where the front went, +inf elsewhere
    if (o_.close_notches) close_notches(r);
    for (const int64_t idx : touched_) {
      const float eta = r.arrival[idx];
      // Border voxels are reached but never conquered (the object keeps off the border): not
      // refused by topology control.
      if (r.inside[idx] || !(eta <= r.level) || place(idx) == Place::kBorder) continue;
      int64_t edges = 0;
      for (int n = 0; n < kLink; ++n) edges += r.inside[idx + step_[n]] != 0;
      if (edges > 0) {
        ++r.blocked;
        r.cut_edges += edges;
      }
    }
    return r;
  }

  uint16_t inside_mask(const std::vector<uint8_t>& inside, int64_t idx) const {
    uint16_t mask = 0;
    for (int n = 0; n < kLink; ++n) mask |= uint16_t(uint16_t(inside[idx + step_[n]] != 0) << n);
    return mask;
  }

  // Adding idx to the object keeps it contractible: its inside link neighbours form one non-empty
  // piece and the others one piece (admit's test with a single front).
  bool simple(const std::vector<uint8_t>& inside, int64_t idx) const {
    const uint16_t mask = inside_mask(inside, idx);
    return mask != 0 && tables_.inside_components[mask] == 1 &&
           tables_.outside_components[mask] == 1;
  }

  // Notches (see levelset.h, Options::close_notches): every bright blocked voxel inside the level
  // next to the object, in index order, in passes until one closes nothing (a slit several
  // voxels long closes from its inner end).
  void close_notches(Result& r) {
    const float level = static_cast<float>(r.level);
    std::vector<int64_t> notches;
    for (const int64_t idx : touched_)
      if (!r.inside[idx] && r.arrival[idx] <= level && f_[idx] >= o_.iso_intensity &&
          place(idx) != Place::kBorder && inside_mask(r.inside, idx) != 0)
        notches.push_back(idx);
    std::sort(notches.begin(), notches.end());
    for (int64_t before = -1; before != r.notches_closed;) {
      before = r.notches_closed;
      for (const int64_t b : notches)
        if (!r.inside[b]) close_notch(r, b, level);
    }
  }

  // Blocked voxel b into the object if it is simple, or once the bright voxels of its 3×3×3 cube
  // that are simple additions went in (smallest η first, ties by index, in rounds until b is
  // simple); where b never becomes simple they come out again in reverse order, each removal
  // undoing a simple addition. Added voxels get η = min(η, t).
  void close_notch(Result& r, int64_t b, float level) {
    auto& inside = r.inside;
    std::vector<int64_t> candidates, added;
    if (!simple(inside, b)) {
      const auto& d = v_.dims;
      for (int64_t dk = -1; dk <= 1; ++dk)
        for (int64_t dj = -1; dj <= 1; ++dj)
          for (int64_t di = -1; di <= 1; ++di) {
            const int64_t y = b + di + d[0] * (dj + d[1] * dk);
            if (y != b && !inside[y] && f_[y] >= o_.iso_intensity && place(y) != Place::kBorder)
              candidates.push_back(y);
          }
      std::sort(candidates.begin(), candidates.end(), [&](int64_t a, int64_t c) {
        return std::pair(r.arrival[a], a) < std::pair(r.arrival[c], c);
      });
      bool closed = false;
      for (bool progress = true; progress && !closed;) {
        progress = false;
        for (const int64_t y : candidates) {
          if (inside[y] || !simple(inside, y)) continue;
          inside[y] = 1;
          added.push_back(y);
          progress = true;
          if ((closed = simple(inside, b))) break;
        }
      }
      if (!closed) {
        for (auto it = added.rbegin(); it != added.rend(); ++it) inside[*it] = 0;
        return;
      }
    }
    inside[b] = 1;
    for (const int64_t y : added) r.arrival[y] = std::min(r.arrival[y], level);
    r.conquered += int64_t(added.size()) + 1;
    r.notch_voxels += int64_t(added.size());
    ++r.notches_closed;
  }

  const Volume& v_;
  const float* f_;
  const Options& o_;
  const StageContext& ctx_;
  const LinkTables& tables_;
  std::array<int64_t, 3> stride_{};
  Divider div_i_, div_j_;
  std::array<int64_t, kLink> step_{};
  std::array<double, kLink> length_{};
  std::array<Eigen::Vector3d, kLink> unit_{};
  std::array<std::array<double, 3>, kLink> weight_{};
  double mean_spacing_ = 1;
  std::array<double, kLink> min_step_cost_{};  // cost_min · length: the least a step costs
  std::vector<uint8_t> state_;                 // VoxelState per voxel; becomes Result::inside
  std::vector<float> eta_;         // η per voxel, +inf where not reached; becomes Result::arrival
  ZeroedArray<uint32_t> labels_;   // label per conquered voxel; empty with a single seed
  std::vector<int64_t> sequence_;  // conquered voxels in conquest order
  std::vector<int64_t> touched_;   // every voxel that left the free state, once
  std::vector<int64_t> is_seed_;
  MonotoneQueue heap_;
  UnionFind uf_;
  struct Merge {
    size_t position;  // conquest count when the fronts merged
    int a, b;
  };
  std::vector<Merge> merge_log_;
  int64_t bright_count_ = 0;
  int64_t popped_ = 0;
  int64_t merges_ = 0;
  size_t keep_ = 0;
  double best_front_ = 0;
};

}  // namespace

const std::vector<Eigen::Vector3i>& neighbour_offsets() {
  static const std::vector<Eigen::Vector3i> offsets(link_tables().offsets.begin(),
                                                    link_tables().offsets.end());
  return offsets;
}

std::vector<Eigen::Vector3i> validate_seeds(const Volume& v,
                                            const std::vector<Eigen::Vector3d>& voxel_coordinates,
                                            const Options& options) {
  std::vector<Eigen::Vector3i> seeds;
  for (const auto& c : voxel_coordinates) {
    const Eigen::Vector3i s = c.array().round().cast<int>();
    std::ostringstream name;
    name << "seed (" << s.x() << "," << s.y() << "," << s.z() << ")";
    if (!c.allFinite() || !v.contains(s.x(), s.y(), s.z()))
      throw InvalidInput(kStage, name.str() + " lies outside the volume of " +
                                     std::to_string(v.dims[0]) + "x" + std::to_string(v.dims[1]) +
                                     "x" + std::to_string(v.dims[2]) + " voxels");
    if (s.x() == 0 || s.y() == 0 || s.z() == 0 || s.x() == v.dims[0] - 1 ||
        s.y() == v.dims[1] - 1 || s.z() == v.dims[2] - 1)
      throw InvalidInput(kStage, name.str() + " lies on the volume border");
    const double f = v.at(s.x(), s.y(), s.z());
    if (f < options.seed_min_intensity) {
      std::ostringstream os;
      os << name.str() << " lies in background (normalised intensity " << f << " < "
         << options.seed_min_intensity << ")";
      throw InvalidInput(kStage, os.str());
    }
    seeds.push_back(s);
  }
  return seeds;
}

Eigen::Vector3i automatic_seed(const Volume& v, const Options& options,
                               const StageContext& context) {
  const auto& d = v.dims;
  const int64_t count = v.voxel_count();
  const std::array<int64_t, 3> stride{1, d[0], d[0] * d[1]};
  ZeroedArray<uint8_t> visited(static_cast<size_t>(count));
  std::vector<int64_t> stack;
  int64_t best_size = 0, best_seed = -1;
  auto box_sum = [&](int64_t idx) {
    double sum = 0;
    for (int64_t dk = -1; dk <= 1; ++dk)
      for (int64_t dj = -1; dj <= 1; ++dj)
        for (int64_t di = -1; di <= 1; ++di) sum += v.data[idx + di + d[0] * (dj + d[1] * dk)];
    return sum;
  };
  // One pass: flood-fill every bright 6-connected component (away from the border), remembering
  // its size and its voxel with the largest 3×3×3 sum (ties: lowest index).
  for (int64_t k = 1; k < d[2] - 1; ++k) {
    context.cancel.throw_if_cancelled(kStage);
    for (int64_t j = 1; j < d[1] - 1; ++j)
      for (int64_t start = v.index(1, j, k), end = v.index(d[0] - 1, j, k); start < end; ++start) {
        // Intensity first: `visited` is then touched only where the volume is bright.
        if (v.data[start] < options.iso_intensity || visited[start]) continue;
        int64_t size = 0, seed = -1;
        double seed_sum = -1;
        visited[start] = 1;
        stack.push_back(start);
        while (!stack.empty()) {
          const int64_t idx = stack.back();
          stack.pop_back();
          ++size;
          const double sum = box_sum(idx);
          if (sum > seed_sum || (sum == seed_sum && idx < seed)) {
            seed_sum = sum;
            seed = idx;
          }
          const std::array<int64_t, 3> c{idx % d[0], (idx / d[0]) % d[1], idx / (d[0] * d[1])};
          for (int a = 0; a < 3; ++a)
            for (int s : {-1, 1}) {
              if (c[a] + s < 1 || c[a] + s > d[a] - 2) continue;
              const int64_t y = idx + s * stride[a];
              if (!visited[y] && v.data[y] >= options.iso_intensity) {
                visited[y] = 1;
                stack.push_back(y);
              }
            }
        }
        if (size > best_size) {
          best_size = size;
          best_seed = seed;
        }
      }
  }
  if (best_seed < 0)
    throw InvalidInput(kStage, "no vessel found: no voxel away from the border reaches the "
                               "normalised intensity " + std::to_string(options.iso_intensity));
  return Eigen::Vector3i(int(best_seed % d[0]), int((best_seed / d[0]) % d[1]),
                         int(best_seed / (d[0] * d[1])));
}

std::vector<float> clipped_arrival(const Result& result, double clip) {
  const size_t count = result.arrival.size();
  std::vector<float> clipped;
  clipped.reserve(count);
  advise_huge_pages(clipped.data(), count * sizeof(float));
  clipped.assign(result.arrival.begin(), result.arrival.end());
  const float c = static_cast<float>(clip);
  std::transform(clipped.begin(), clipped.end(), clipped.begin(),
                 [c](float eta) { return std::min(eta, c); });
  return clipped;
}

Result run(const Volume& normalized, const std::vector<Eigen::Vector3i>& seeds,
           const Options& options, const StageContext& context) {
  if (normalized.empty()) throw InvalidInput(kStage, "empty volume");
  if (seeds.empty()) throw InvalidInput(kStage, "no seed given");
  if (!(options.cut_fraction > 0.5 && options.cut_fraction < 1))
    throw InvalidInput(kStage, "cut_fraction must be in (0.5, 1)");
  if (!(options.cost_min > 0)) throw InvalidInput(kStage, "cost_min must be > 0");
  if (options.level && !(*options.level > 0)) throw InvalidInput(kStage, "level must be > 0");
  for (int a = 0; a < 3; ++a)
    if (normalized.dims[a] < 3) throw InvalidInput(kStage, "volume is thinner than 3 voxels");
  if (normalized.voxel_count() > int64_t(kIndexMask))
    throw ResourceExhausted(kStage, "volume has more than 2^33 voxels");
  Marcher marcher(normalized, options, context);
  return marcher.run(seeds);
}

}  // namespace angiomesh::levelset
