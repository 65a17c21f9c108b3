// The CGAL part of stage 5: coarse copy, mean curvature flow contraction, parent vertices
// (steps 1-3 of core/skeleton/skeleton.h).
#include "angiomesh/skeleton/skeleton_internal.h"

#include "angiomesh/mesh/closed_mesh.h"
#include "angiomesh/mesh/io.h"
#include "angiomesh/util/error.h"

#include <sys/mman.h>

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <new>
#include <vector>

// Address-ordered allocation for CGAL's contraction (reproducibility, docs/conditioning-skeleton.md).
//
// CGAL's Mean_curvature_flow_skeletonization copies the mesh into a Polyhedron_3, whose handles
// are pointers, and orders its collapse candidates in a std::set of those handles: the collapse
// order, and so the skeleton, follows heap addresses, which depend on whatever the process
// allocated before (another job, a test, worker threads). Every CGAL container of this file takes
// its allocator from the CGAL_ALLOCATOR macro, so it is defined, before any CGAL header, as an
// allocator that serves one contraction from one contiguous reservation in allocation order: the
// relative order of any two addresses is then a function of the sequence of allocations, which is
// a function of the input. Freed blocks are reused last-in first-out per size, which is just as
// deterministic and keeps the footprint that of a general-purpose heap. Outside a contraction
// (no arena active on the thread) the allocator is std::allocator's operator new.
namespace angiomesh::skeleton::detail {

class OrderedArena {
 public:
  // Reserves address space only; pages are committed as they are touched (MAP_NORESERVE).
  explicit OrderedArena(size_t bytes) : size_(bytes) {
    void* p = ::mmap(nullptr, bytes, PROT_READ | PROT_WRITE,
                     MAP_PRIVATE | MAP_ANONYMOUS | MAP_NORESERVE, -1, 0);
    base_ = p == MAP_FAILED ? nullptr : static_cast<std::byte*>(p);
  }
  ~OrderedArena() {
    if (base_) ::munmap(base_, size_);
  }
  OrderedArena(const OrderedArena&) = delete;
  OrderedArena& operator=(const OrderedArena&) = delete;

  bool reserved() const { return base_ != nullptr; }
  size_t used() const { return used_; }  // bytes handed out from the reservation, high-water
  bool owns(const void* p) const {
    const auto* b = static_cast<const std::byte*>(p);
    return base_ && b >= base_ && b < base_ + size_;
  }
  // nullptr when the reservation is used up (the caller falls back to operator new).
  void* allocate(size_t bytes) {
    bytes = rounded(bytes);
    if (const size_t c = bytes / kGrain; c < free_.size() && !free_[c].empty()) {
      void* p = free_[c].back();
      free_[c].pop_back();
      return p;
    }
    if (!base_ || size_ - used_ < bytes) return nullptr;
    void* p = base_ + used_;
    used_ += bytes;
    return p;
  }
  void deallocate(void* p, size_t bytes) {
    const size_t c = rounded(bytes) / kGrain;
    if (c >= free_.size()) free_.resize(c + 1);
    free_[c].push_back(p);
  }

  // The arena serving allocations on this thread, or nullptr.
  static OrderedArena*& current() {
    thread_local OrderedArena* arena = nullptr;
    return arena;
  }

 private:
  static constexpr size_t kGrain = 16;  // alignment and size class granularity, bytes
  static size_t rounded(size_t bytes) {
    return (std::max<size_t>(bytes, 1) + kGrain - 1) / kGrain * kGrain;
  }

  std::byte* base_ = nullptr;
  size_t size_ = 0, used_ = 0;
  std::vector<std::vector<void*>> free_;  // freed blocks per size class, reused LIFO
};

// Makes `arena` the current one of this thread for the scope's lifetime.
class ArenaScope {
 public:
  explicit ArenaScope(OrderedArena& arena) : previous_(OrderedArena::current()) {
    if (arena.reserved()) OrderedArena::current() = &arena;
  }
  ~ArenaScope() { OrderedArena::current() = previous_; }
  ArenaScope(const ArenaScope&) = delete;
  ArenaScope& operator=(const ArenaScope&) = delete;

 private:
  OrderedArena* previous_;
};

template <class T>
struct OrderedAllocator {
  using value_type = T;
  OrderedAllocator() noexcept = default;
  template <class U>
  OrderedAllocator(const OrderedAllocator<U>&) noexcept {}

  T* allocate(size_t n) {
    static_assert(alignof(T) <= 16, "OrderedArena aligns to 16 bytes");
    if (OrderedArena* arena = OrderedArena::current())
      if (void* p = arena->allocate(n * sizeof(T))) return static_cast<T*>(p);
    return static_cast<T*>(::operator new(n * sizeof(T)));
  }
  void deallocate(T* p, size_t n) noexcept {
    OrderedArena* arena = OrderedArena::current();
    if (arena && arena->owns(p)) {
      arena->deallocate(p, n * sizeof(T));
    } else {
      ::operator delete(p);
    }
  }
  template <class U>
  bool operator==(const OrderedAllocator<U>&) const noexcept { return true; }
  template <class U>
  bool operator!=(const OrderedAllocator<U>&) const noexcept { return false; }
};

}  // namespace angiomesh::skeleton::detail

#ifdef CGAL_ALLOCATOR
#error "skeleton_mcf.cpp defines CGAL_ALLOCATOR itself; include it before any CGAL header"
#endif
#define CGAL_ALLOCATOR(T) ::angiomesh::skeleton::detail::OrderedAllocator<T>

#include <CGAL/Mean_curvature_flow_skeletonization.h>
#include <CGAL/Polygon_mesh_processing/measure.h>
#include <CGAL/Polygon_mesh_processing/remesh.h>
#include <CGAL/Random.h>
#include <CGAL/Simple_cartesian.h>
#include <CGAL/Surface_mesh.h>
#include <spdlog/spdlog.h>

#include <chrono>
#include <cmath>
#include <limits>
#include <unordered_map>

namespace angiomesh::skeleton::detail {
namespace {

namespace PMP = CGAL::Polygon_mesh_processing;
// Simple_cartesian (as CGAL's skeletonization examples): the contraction needs no exact predicates,
// and a kernel of its own keeps this file's CGAL instantiations (remeshing, simplification) apart
// from those of conditioning.cpp, which are compiled with other CGAL options (one definition rule).
using K = CGAL::Simple_cartesian<double>;
using Point = K::Point_3;
using SurfaceMesh = CGAL::Surface_mesh<Point>;
using Skeletonization = CGAL::Mean_curvature_flow_skeletonization<SurfaceMesh>;
using Clock = std::chrono::steady_clock;
constexpr const char* kStage = "skeleton";

double since(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
}

// The stage's input as a CGAL mesh (and the coarse copy, built from the same soup); InvalidInput
// names what is not a triangle 2-manifold.
SurfaceMesh to_surface_mesh(const PolygonSoup& soup) {
  SurfaceMesh sm;
  sm.reserve(SurfaceMesh::size_type(soup.points.size()),
             SurfaceMesh::size_type(3 * soup.faces.size() / 2),
             SurfaceMesh::size_type(soup.faces.size()));
  for (const auto& p : soup.points) sm.add_vertex(Point(p.x(), p.y(), p.z()));
  for (const auto& f : soup.faces) {
    if (f.size() != 3) throw InvalidInput(kStage, "mesh has a non-triangle face");
    if (sm.add_face(SurfaceMesh::Vertex_index(SurfaceMesh::size_type(f[0])),
                    SurfaceMesh::Vertex_index(SurfaceMesh::size_type(f[1])),
                    SurfaceMesh::Vertex_index(SurfaceMesh::size_type(f[2]))) ==
        SurfaceMesh::null_face())
      throw InvalidInput(kStage, "mesh is not a 2-manifold (a face could not be added)");
  }
  return sm;
}

// The mesh with its shortest edges collapsed to their midpoints, shortest first (the lengths
// updated after each collapse), until `target_vertices` are left: mesh::collapse_to_vertex_count,
// CGAL's Surface_mesh_simplification with Edge_length_cost and Midpoint_placement on flat arrays
// (link condition, no star face flips or degenerates), ~4× faster (AVM: 114k collapses).
PolygonSoup coarsened(const PolygonSoup& soup, int64_t target_vertices) {
  mesh::ClosedMeshDefects defects;
  mesh::ClosedMesh m = mesh::build_closed_mesh(soup, defects);
  if (defects.boundary_or_non_manifold_edges > 0 || defects.non_manifold_vertices > 0)
    throw InvalidInput(kStage, "mesh is not a closed 2-manifold");
  mesh::collapse_to_vertex_count(m, target_vertices);
  return mesh::to_soup(m);
}

// Nearest-point queries over the coarse vertices through a uniform grid of cell size h.
class NearestVertex {
 public:
  NearestVertex(const SurfaceMesh& sm, double h) : sm_(sm), h_(h) {
    for (auto v : sm.vertices()) cells_[key(cell(sm.point(v)))].push_back(v);
  }
  SurfaceMesh::Vertex_index operator()(const Point& p) const {
    const auto c = cell(p);
    SurfaceMesh::Vertex_index best;
    double best_d = std::numeric_limits<double>::infinity();
    for (int ring = 1; ring < 64; ++ring) {
      for (int64_t i = c[0] - ring; i <= c[0] + ring; ++i)
        for (int64_t j = c[1] - ring; j <= c[1] + ring; ++j)
          for (int64_t k = c[2] - ring; k <= c[2] + ring; ++k) {
            const auto it = cells_.find(key({i, j, k}));
            if (it == cells_.end()) continue;
            for (auto v : it->second) {
              const double d = CGAL::squared_distance(p, sm_.point(v));
              if (d < best_d) best_d = d, best = v;
            }
          }
      // Every vertex within ring·h has been seen: the best is final once it is that close.
      if (best_d <= (ring * h_) * (ring * h_)) return best;
    }
    return best;
  }

 private:
  std::array<int64_t, 3> cell(const Point& p) const {
    return {int64_t(std::floor(p.x() / h_)), int64_t(std::floor(p.y() / h_)),
            int64_t(std::floor(p.z() / h_))};
  }
  static uint64_t key(const std::array<int64_t, 3>& c) {
    return (uint64_t(c[0] & 0x1fffff) << 42) | (uint64_t(c[1] & 0x1fffff) << 21) |
           uint64_t(c[2] & 0x1fffff);
  }
  const SurfaceMesh& sm_;
  double h_;
  std::unordered_map<uint64_t, std::vector<SurfaceMesh::Vertex_index>> cells_;
};

}  // namespace

RawSkeleton contract(const TriMesh& mesh, const Options& o, const StageContext& context) {
  RawSkeleton raw;
  // CGAL's spatial sorts (the Delaunay triangulation behind the medial poles) draw from the
  // process-wide default random generator, whose state depends on whatever CGAL ran before in
  // this process (another job, a test); a fixed seed makes the skeleton a function of its input.
  CGAL::get_default_random() = CGAL::Random(0);
  const PolygonSoup soup = mesh::to_soup(mesh);
  const SurfaceMesh full = to_surface_mesh(soup);
  if (!CGAL::is_closed(full)) throw InvalidInput(kStage, "mesh is not closed");

  // 1. Coarse copy (see skeleton.h): shortest-edge-first collapses to the midpoint on flat
  //    halfedge arrays (link condition, so the topology survives; no star face flips) down to
  //    the target count, then one round of isotropic remeshing at the mean edge length of
  //    equilateral triangles of that count, V ≈ 2A / (√3 L²), to even out the triangles for the
  //    contraction's cotangent weights.
  auto t = Clock::now();
  // The copy keeps at least a quarter of the vertices: a fixed count would erase the thin
  // vessels of a large tree (the paper-scale phantom kept 31 of its 200 junctions at 7k).
  const int64_t coarse_target = std::max<int64_t>(o.max_contraction_vertices,
                                                  int64_t(full.number_of_vertices()) / 4);
  const bool coarsen = int64_t(full.number_of_vertices()) > coarse_target;
  double coarse_edge = 0;
  SurfaceMesh coarse;
  if (coarsen) {
    const double area = PMP::area(full);
    coarse_edge = std::sqrt(2 * area / (std::sqrt(3.0) * double(coarse_target)));
    coarse = to_surface_mesh(coarsened(soup, coarse_target));
    spdlog::debug("skeleton: coarse copy: {} collapses to {} vertices, {:.2f} s",
                  full.number_of_vertices() - coarse.number_of_vertices(),
                  coarse.number_of_vertices(), since(t));
    PMP::isotropic_remeshing(faces(coarse), coarse_edge, coarse,
                             PMP::parameters::number_of_iterations(1)
                                 .number_of_relaxation_steps(1)
                                 .protect_constraints(false));
    coarse.collect_garbage();
  } else {
    coarse = full;
  }
  raw.contraction_vertices = int64_t(coarse.number_of_vertices());
  raw.seconds_coarsening = since(t);
  context.cancel.throw_if_cancelled(kStage);
  context.progress(0.1, "contracting");

  // 2. Mean curvature flow contraction [19], one step at a time so cancellation is prompt. The
  //    contraction's CGAL containers live in an address-ordered arena (top of the file). It
  //    reserves 64 KiB of address space per coarse vertex, far more than it touches (see the
  //    debug line at the end), and only the touched pages are memory.
  t = Clock::now();
  OrderedArena arena(std::max<size_t>(size_t(1) << 30, size_t(coarse.number_of_vertices()) << 16));
  if (!arena.reserved())
    spdlog::warn("skeleton: no address space for the ordered arena; the skeleton may differ "
                 "between processes");
  const ArenaScope arena_scope(arena);
  Skeletonization mcs(coarse);
  mcs.set_max_iterations(std::size_t(o.max_iterations));
  mcs.set_area_variation_factor(o.area_variation_factor);
  mcs.set_quality_speed_tradeoff(o.quality_speed_tradeoff);
  mcs.set_is_medially_centered(o.medially_centered);
  mcs.set_medially_centered_speed_tradeoff(o.medially_centered_speed_tradeoff);
  const double area0 = PMP::area(coarse);
  double last_area = 0;
  for (raw.iterations = 0; raw.iterations < o.max_iterations;) {
    context.cancel.throw_if_cancelled(kStage);
    mcs.contract();
    ++raw.iterations;
    const double area = PMP::area(mcs.meso_skeleton());
    if (std::abs(last_area - area) / area0 < o.area_variation_factor) break;
    last_area = area;
    context.progress(0.1 + 0.7 * raw.iterations / o.max_iterations, "contracting");
  }
  Skeletonization::Skeleton graph;
  mcs.convert_to_skeleton(graph);
  raw.seconds_contraction = since(t);

  // 3. Parent vertices on the full mesh.
  const size_t n = boost::num_vertices(graph);
  raw.positions.resize(n);
  raw.parents.resize(n);
  std::vector<int32_t> node_of_coarse(coarse.number_of_vertices(), -1);
  for (size_t i = 0; i < n; ++i) {
    const Point& p = graph[i].point;
    raw.positions[i] = Eigen::Vector3d(p.x(), p.y(), p.z());
    for (auto v : graph[i].vertices) node_of_coarse[size_t(v)] = int32_t(i);
  }
  for (auto e : CGAL::make_range(boost::edges(graph)))
    raw.edges.emplace_back(int32_t(boost::source(e, graph)), int32_t(boost::target(e, graph)));
  if (!coarsen) {
    for (auto v : full.vertices())
      if (node_of_coarse[size_t(v)] >= 0) raw.parents[size_t(node_of_coarse[size_t(v)])].push_back(int32_t(v));
  } else {
    const NearestVertex nearest(coarse, coarse_edge);
    for (auto v : full.vertices()) {
      const auto c = nearest(full.point(v));
      if (c == SurfaceMesh::null_vertex() || node_of_coarse[size_t(c)] < 0) continue;
      raw.parents[size_t(node_of_coarse[size_t(c)])].push_back(int32_t(v));
    }
  }
  spdlog::debug("skeleton: contracted {} vertices in {} steps ({:.2f} s, arena {:.1f} MiB), {} "
                "nodes, {} edges", raw.contraction_vertices, raw.iterations,
                raw.seconds_contraction, double(arena.used()) / (1 << 20), n, raw.edges.size());
  return raw;
}

}  // namespace angiomesh::skeleton::detail
