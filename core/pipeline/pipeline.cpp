#include "angiomesh/pipeline/pipeline.h"

#include "angiomesh/assembly/assembly.h"
#include "angiomesh/conditioning/conditioning.h"
#include "angiomesh/isosurface/isosurface.h"
#include "angiomesh/junctions/junction_mesher.h"
#include "angiomesh/junctions/recombine.h"
#include "angiomesh/levelset/levelset.h"
#include "angiomesh/mesh/conform.h"
#include "angiomesh/mesh/io.h"
#include "angiomesh/mesh/report.h"
#include "angiomesh/segmentation/segmentation.h"
#include "angiomesh/skeleton/skeleton.h"
#include "angiomesh/tubes/tubes.h"
#include "angiomesh/util/error.h"
#include "angiomesh/volume/io.h"

#include <spdlog/spdlog.h>
#include <sys/resource.h>
#include <tbb/task_arena.h>
#include <tbb/task_group.h>
#include <time.h>
#include <algorithm>
#include <array>
#include <atomic>
#include <bit>
#include <chrono>
#include <exception>
#include <map>
#include <mutex>
#include <numeric>
#include <optional>
#include <set>

namespace angiomesh::pipeline {
namespace {

double cpu_seconds() {
  timespec t{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
  return double(t.tv_sec) + 1e-9 * double(t.tv_nsec);
}

int64_t peak_rss_bytes() {
  rusage usage{};
  getrusage(RUSAGE_SELF, &usage);
  return int64_t(usage.ru_maxrss) * 1024;
}

nlohmann::json vec3(const Eigen::Vector3d& v) { return {v.x(), v.y(), v.z()}; }

// The samples of one interface, in the order of its segmentation::Interface::loop, and their ids
// in the assembly's point list.
struct InterfaceSamples {
  std::vector<Eigen::Vector3d> points;
  std::vector<int32_t> ids;
};

// Everything the stages hand to each other within one run.
// One patch for the junction mesher: junction and endpoint segments joined across the interfaces
// between them (a cut between two junction segments — a chain too short or too branched for a
// tube — bounds no tube, so the two are meshed as one), bounded by the interfaces to tubes.
struct JunctionPatch {
  std::vector<int32_t> segments;    // sorted; the first names the piece
  std::vector<int32_t> interfaces;  // the boundary: interfaces to tube segments
  TriMesh mesh;
  std::vector<int32_t> to_result;   // per patch vertex, its segmented-mesh vertex
  std::vector<std::vector<int32_t>> loops;  // per interface: patch vertices, boundary direction
  std::vector<char> along;          // per interface: loops[i] runs along Interface::loop
};

struct State {
  State(const Input& i, const Params& p) : input(i), params(p) {}
  const Input& input;
  const Params& params;
  std::shared_ptr<Volume> volume;  // normalised to [0,1]
  levelset::Options levelset_options;
  levelset::Result levelset;
  std::shared_ptr<PolygonSoup> mesh;  // the latest mesh artifact (the run's result mesh)
  double voxel_size = 0;              // mean spacing of the volume; 0 for a surface input
  TriMesh conditioned;                // stage 4 output, the reference of later distances
  std::shared_ptr<const PolygonSoup> conditioned_soup;  // the same as a soup (its artifact)
  double target_edge_length = 0;      // mm, the value stage 4 used (auto resolved)
  skeleton::Skeleton skeleton;
  segmentation::Result segmentation;
  std::vector<assembly::Piece> pieces;       // stages 7-8: the meshed segments
  // Stage 7 (MIQ): per interface, the boundary vertices of the junction mesh on it, which the tube
  // on its other side takes as its samples (empty: the interface keeps the cut's polygon).
  std::vector<InterfaceSamples> interface_samples;
  // Points the pieces share beyond the segmented mesh's vertices: the interface samples. Piece
  // ids index the segmented mesh's vertices first, then these (sample_base = its vertex count).
  std::vector<Eigen::Vector3d> sample_points;
  std::vector<int32_t> interface_patch;  // per interface: the miq_patches entry meshed beside it
  struct MiqPatch {
    std::vector<int32_t> segments, interfaces;
    // The patch itself, for stage 8's fallbacks when its quads cross another piece (see
    // run_tubes): quads on its own triangles (where they were on its triangles coarsened by
    // collapses), then flat quads on its own triangles, then its triangles.
    std::shared_ptr<const JunctionPatch> patch;
    bool collapsed = false;  // its quads were recombined on its triangles coarsened by collapses
    int fallbacks = 0;       // how many of those quad fallbacks it has had
    std::vector<Eigen::Vector3d> crossed_at;  // where its quads crossed another piece
  };
  std::vector<MiqPatch> miq_patches;     // stage 7's patches meshed by MIQ
  double junction_hausdorff = 0;  // mm: the farthest junction mesh from its triangles (stage 7)
  std::optional<mesh::Report> final_report;  // stage 9's check, reused for the run's report
  nlohmann::json input_json;
};

struct Stage {
  const char* name;
  // Runs the stage on the state; returns its statistics and fills the artifact.
  nlohmann::json (*run)(State&, const StageContext&, Artifact&);
};

nlohmann::json run_volume(State& s, const StageContext& ctx, Artifact& artifact) {
  ctx.progress(0, "reading");
  volume::ReadOptions read_options;
  read_options.max_voxels = s.params.max_voxels;
  volume::VolumeInfo info;
  Volume v;
  if (s.input.volume) {
    if (s.input.volume->voxel_count() > s.params.max_voxels)
      throw ResourceExhausted("volume", "volume of " + std::to_string(s.input.volume->voxel_count()) +
                                            " voxels exceeds max_voxels");
    v = *s.input.volume;
    info.format = "raw";
  } else {
    v = volume::read(s.input.path, read_options, &info);
  }
  const auto [lo_it, hi_it] = std::minmax_element(v.data.begin(), v.data.end());
  const double raw_min = v.empty() ? 0 : *lo_it, raw_max = v.empty() ? 0 : *hi_it;
  if (v.empty() || raw_min == raw_max)
    throw InvalidInput("volume", "no vessel found: the volume is constant");
  ctx.progress(0.7, "normalising");
  volume::NormalizeOptions n;
  n.percentile_low = s.params.percentile_low;
  n.percentile_high = s.params.percentile_high;
  if (s.params.window_low) {
    n.window_low = *s.params.window_low;
    n.window_high = *s.params.window_high;
  }
  const auto window = volume::normalize(v, n);
  s.volume = std::make_shared<Volume>(std::move(v));
  s.voxel_size = s.volume->spacing.mean();
  s.input_json = {{"path", s.input.path.string()},
                  {"format", info.format},
                  {"dims", {s.volume->dims[0], s.volume->dims[1], s.volume->dims[2]}},
                  {"spacing", vec3(s.volume->spacing)},
                  {"origin", vec3(s.volume->origin)}};
  artifact.kind = Artifact::Kind::kVolume;
  artifact.volume = s.volume;
  return {{"dims", s.input_json["dims"]},
          {"spacing", s.input_json["spacing"]},
          {"format", info.format},
          {"raw_min", raw_min},
          {"raw_max", raw_max},
          {"window", {window.low, window.high}}};
}

nlohmann::json run_levelset(State& s, const StageContext& ctx, Artifact& artifact) {
  auto& o = s.levelset_options;
  o.cost_min = s.params.cost_min;
  o.close_notches = s.params.close_notches;
  o.level = s.params.level;
  std::vector<Eigen::Vector3i> seeds;
  std::string seed_rule = "given";
  if (s.params.seeds.empty()) {
    ctx.progress(0, "finding a seed");
    seeds.push_back(levelset::automatic_seed(*s.volume, o, ctx));
    seed_rule = "automatic";
  } else {
    std::vector<Eigen::Vector3d> coordinates;
    for (const auto& seed : s.params.seeds)
      coordinates.push_back(seed.kind == Seed::Kind::kVoxel ? seed.value
                                                            : s.volume->to_voxel(seed.value));
    seeds = levelset::validate_seeds(*s.volume, coordinates, o);
  }
  s.levelset = levelset::run(*s.volume, seeds, o, ctx);
  const auto& r = s.levelset;
  auto arrival = std::make_shared<Volume>();
  arrival->dims = s.volume->dims;
  arrival->spacing = s.volume->spacing;
  arrival->origin = s.volume->origin;
  arrival->direction = s.volume->direction;
  // The artifact is η clipped to 2t (unreached voxels too), enough to re-contour any level <= 2t.
  arrival->data = levelset::clipped_arrival(r, 2 * r.level);
  artifact.kind = Artifact::Kind::kVolume;
  artifact.volume = arrival;
  nlohmann::json seed_list = nlohmann::json::array();
  for (const auto& seed : r.seeds) seed_list.push_back({seed.x(), seed.y(), seed.z()});
  return {{"level", r.level},          {"level_rule", r.level_automatic ? "auto" : "given"},
          {"seeds", seed_list},        {"seed_rule", seed_rule},
          {"conquered_voxels", r.conquered}, {"blocked_voxels", r.blocked},
          {"cut_edges", r.cut_edges},  {"merges", r.merges},
          {"notches_closed", r.notches_closed}, {"notch_voxels", r.notch_voxels},
          {"fronts", r.components},    {"heap_pops", r.popped},
          {"voxels_per_second", r.seconds > 0 ? double(r.popped) / r.seconds : 0.0}};
}

nlohmann::json run_isosurface(State& s, const StageContext& ctx, Artifact& artifact) {
  isosurface::Options o;
  o.cut_fraction = s.levelset_options.cut_fraction;
  o.iso_intensity = s.levelset_options.iso_intensity;
  auto r = isosurface::run(*s.volume, s.levelset, o, ctx);
  s.mesh = std::make_shared<PolygonSoup>(std::move(r.mesh));
  artifact.kind = Artifact::Kind::kMesh;
  artifact.mesh = s.mesh;
  // Marching tetrahedra share every edge between exactly two triangles (E = 3F/2), so these
  // counts need no mesh traversal; the run's final report checks the mesh independently.
  const auto v = static_cast<int64_t>(s.mesh->points.size());
  const auto f = static_cast<int64_t>(s.mesh->faces.size());
  return {{"vertices", v},
          {"faces", f},
          {"euler_characteristic", v - f / 2},
          {"cut_faces", r.cut_faces},
          {"intensity_placed_vertices", r.intensity_vertices}};
}

// Stage 4. A surface input starts here: it is capped and checked by prepare_surface first.
nlohmann::json run_conditioning(State& s, const StageContext& ctx, Artifact& artifact) {
  nlohmann::json repair_json;
  if (!s.mesh) {
    ctx.progress(0, "reading the surface");
    auto repair = conditioning::prepare_surface(mesh::read(s.input.path), ctx);
    repair_json = {{"holes_filled", repair.holes_filled},
                   {"cap_faces", repair.cap_faces},
                   {"polygons_split", repair.polygons_split},
                   {"unreferenced_removed", repair.unreferenced_removed}};
    s.input_json = {{"path", s.input.path.string()},
                    {"format", "surface"},
                    {"vertices", repair.surface.points.size()},
                    {"faces", repair.surface.faces.size()}};
    s.mesh = std::make_shared<PolygonSoup>(std::move(repair.surface));
  }
  conditioning::Options o;
  o.target_edge_length = s.params.target_edge_length;
  o.voxel_size = s.voxel_size;
  o.smoothing_iterations = s.params.smoothing_iterations;
  auto r = conditioning::run(*s.mesh, o, ctx);
  s.target_edge_length = r.stats.target_edge_length;
  s.conditioned = std::move(r.mesh);
  s.mesh = std::make_shared<PolygonSoup>(std::move(r.soup));
  s.conditioned_soup = s.mesh;
  artifact.kind = Artifact::Kind::kMesh;
  artifact.mesh = s.mesh;
  nlohmann::json stats = conditioning::to_json(r.stats);
  if (!repair_json.is_null()) stats["surface_repair"] = repair_json;
  return stats;
}

// Stage 5. The artifact is the skeleton as JSON (nodes, edges, radii); its VTK polyline form is
// skeleton::to_vtk of the same data.
nlohmann::json run_skeleton(State& s, const StageContext& ctx, Artifact& artifact) {
  skeleton::Options o;
  o.prune_factor = s.params.prune_factor;
  auto r = skeleton::run(s.conditioned, o, ctx);
  s.skeleton = std::move(r.skeleton);
  artifact.kind = Artifact::Kind::kJson;
  artifact.json = skeleton::to_json(s.skeleton);
  return skeleton::to_json(r.stats);
}

// Stage 6. The artifact is the split mesh with per-face "segment" and "kind"; its JSON lists the
// segments and interfaces.
nlohmann::json run_segmentation(State& s, const StageContext& ctx, Artifact& artifact) {
  segmentation::Options o;
  o.junction_radius_factor = s.params.junction_radius_factor;
  o.min_tube_length = s.params.short_tube_factor * s.target_edge_length;
  s.segmentation = segmentation::run(s.conditioned, s.skeleton, o, ctx);
  s.mesh = std::make_shared<PolygonSoup>(segmentation::to_soup(s.segmentation));
  artifact.kind = Artifact::Kind::kMesh;
  artifact.mesh = s.mesh;
  artifact.json = segmentation::to_json(s.segmentation);
  return segmentation::to_json(s.segmentation.stats);
}

// The pieces' meshes side by side (not merged), an intermediate artifact of stages 7 and 8.
// `tubes`: the tube pieces; else the junction and endpoint pieces.
std::shared_ptr<PolygonSoup> pieces_soup(const std::vector<assembly::Piece>& pieces, bool tubes) {
  auto soup = std::make_shared<PolygonSoup>();
  auto& segment = soup->face_ints["segment"];
  for (const auto& piece : pieces) {
    if ((piece.kind == int32_t(segmentation::Kind::kTube)) != tubes) continue;
    const auto base = int32_t(soup->points.size());
    for (auto v : piece.mesh.vertices()) {
      const auto& p = piece.mesh.point(v);
      soup->points.emplace_back(p[0], p[1], p[2]);
    }
    for (auto f : piece.mesh.faces()) {
      std::vector<int32_t> face;
      for (auto v : piece.mesh.fv_range(f)) face.push_back(base + v.idx());
      soup->faces.push_back(std::move(face));
      segment.push_back(piece.segment);
    }
  }
  return soup;
}

// A segment kept as its conditioned triangles, every vertex shared with the segmented mesh.
assembly::Piece triangles_piece(const segmentation::Result& seg, int32_t segment) {
  assembly::Piece piece;
  piece.segment = segment;
  piece.kind = int32_t(seg.segments[size_t(segment)].kind);
  const TriMesh part = segmentation::extract(seg, segment, &piece.shared);
  for (auto v : part.vertices()) piece.mesh.add_vertex(part.point(v));
  for (auto f : part.faces()) {
    std::vector<OpenMesh::VertexHandle> corners;
    for (auto v : part.fv_range(f)) corners.emplace_back(v.idx());
    piece.mesh.add_face(corners);
  }
  return piece;
}

// The boundary loop of `mesh` through vertex `start`, in the direction of its boundary halfedges.
std::vector<int32_t> boundary_loop(const TriMesh& mesh, int32_t start, const char* stage) {
  OpenMesh::HalfedgeHandle h;
  for (auto out : mesh.voh_range(OpenMesh::VertexHandle(start)))
    if (mesh.is_boundary(out)) h = out;
  if (!h.is_valid()) throw InternalError(stage, "an interface vertex is not on the piece's boundary");
  std::vector<int32_t> loop;
  for (auto g = h;; g = mesh.next_halfedge_handle(g)) {
    loop.push_back(mesh.from_vertex_handle(g).idx());
    if (mesh.next_halfedge_handle(g) == h || loop.size() > mesh.n_vertices())
      break;
  }
  return loop;
}

// Per vertex of the segmented mesh, its index in a piece extracted with map `to_result` (-1: not
// in the piece).
std::vector<int32_t> invert_map(const std::vector<int32_t>& to_result, size_t result_vertices) {
  std::vector<int32_t> local(result_vertices, -1);
  for (size_t v = 0; v < to_result.size(); ++v) local[size_t(to_result[v])] = int32_t(v);
  return local;
}

// Whether a piece's boundary loop (piece vertex ids, `local` mapping segmented-mesh vertices to
// them) runs in the direction of the interface's loop.
bool same_direction(const std::vector<int32_t>& piece_loop, const std::vector<int32_t>& loop,
                    const std::vector<int32_t>& local) {
  return piece_loop.size() > 1 && loop.size() > 1 && piece_loop[1] == local[size_t(loop[1])];
}

// Stage 7, junction_mesher=triangles, or one junction patch under junction_fallback=triangles:
// each segment keeps its conditioned triangles, every vertex the segmented mesh's own.
void keep_triangles(State& s, const std::vector<int32_t>& segments, int64_t& faces) {
  for (int32_t segment : segments) {
    assembly::Piece piece = triangles_piece(s.segmentation, segment);
    faces += int64_t(piece.mesh.n_faces());
    s.pieces.push_back(std::move(piece));
  }
}

std::vector<JunctionPatch> junction_patches(const segmentation::Result& seg) {
  const auto n = seg.segments.size();
  auto is_tube = [&](int32_t i) { return seg.segments[size_t(i)].kind == segmentation::Kind::kTube; };
  std::vector<int32_t> root(n);
  std::iota(root.begin(), root.end(), 0);
  auto find = [&](int32_t i) {
    while (root[size_t(i)] != i) i = root[size_t(i)] = root[size_t(root[size_t(i)])];
    return i;
  };
  for (const auto& in : seg.interfaces)
    if (!is_tube(in.junction_segment) && !is_tube(in.tube_segment)) {
      const int32_t a = find(in.junction_segment), b = find(in.tube_segment);
      root[size_t(std::max(a, b))] = std::min(a, b);
    }
  std::vector<JunctionPatch> patches;
  std::vector<int32_t> patch_of(n, -1);
  for (size_t i = 0; i < n; ++i) {
    if (is_tube(int32_t(i))) continue;
    const int32_t r = find(int32_t(i));
    if (patch_of[size_t(r)] < 0) {
      patch_of[size_t(r)] = int32_t(patches.size());
      patches.emplace_back();
    }
    patches[size_t(patch_of[size_t(r)])].segments.push_back(int32_t(i));
  }
  for (size_t k = 0; k < seg.interfaces.size(); ++k) {
    const auto& in = seg.interfaces[k];
    const bool a = is_tube(in.junction_segment), b = is_tube(in.tube_segment);
    if (a == b) continue;  // inside a patch, or between two tubes (never made by the cutter)
    const int32_t side = a ? in.tube_segment : in.junction_segment;
    patches[size_t(patch_of[size_t(find(side))])].interfaces.push_back(int32_t(k));
  }
  for (auto& patch : patches) {
    patch.mesh = segmentation::extract(seg, patch.segments, &patch.to_result);
    const auto local = invert_map(patch.to_result, seg.mesh.n_vertices());
    for (int32_t k : patch.interfaces) {
      const auto& loop = seg.interfaces[size_t(k)].loop;
      if (local[size_t(loop[0])] < 0)
        throw InternalError("junctions", "junction segment " + std::to_string(patch.segments[0]) +
                                             " does not hold its interface's vertices");
      patch.loops.push_back(boundary_loop(patch.mesh, local[size_t(loop[0])], "junctions"));
      patch.along.push_back(same_direction(patch.loops.back(), loop, local));
    }
  }
  return patches;
}

// The quad fallback's options as the parameters set them.
junctions::RecombineOptions recombine_options(const State& s) {
  junctions::RecombineOptions o;
  o.target_edge_length = s.target_edge_length;
  o.coarse_max_faces = s.params.recombine_coarse_max_faces;
  o.decimate_large = s.params.recombine_decimate;
  o.decimate_scale = s.params.recombine_decimate_scale;
  o.max_pair_deviation = s.params.recombine_pair_deviation;
  o.coarse_scale = s.params.recombine_coarse_scale;
  return o;
}

// The piece of junction mesh jm of patch `patch` (miq_patches entry patch_id): its boundary
// vertices become its interfaces' samples, which the tubes beside it take.
assembly::Piece junction_piece(State& s, const JunctionPatch& patch, int32_t patch_id,
                               junctions::JunctionMesh& jm) {
  const auto& seg = s.segmentation;
  const int32_t base = int32_t(seg.mesh.n_vertices());
  assembly::Piece piece;
  piece.segment = patch.segments[0];
  piece.kind = int32_t(patch.segments.size() == 1 ? seg.segments[size_t(patch.segments[0])].kind
                                                  : segmentation::Kind::kJunction);
  piece.shared.assign(jm.mesh.n_vertices(), -1);
  for (size_t b = 0; b < patch.interfaces.size(); ++b) {
    auto ids = jm.boundary[b];
    if (!patch.along[b]) std::reverse(ids.begin(), ids.end());
    auto& samples = s.interface_samples[size_t(patch.interfaces[b])];
    samples = {};
    s.interface_patch[size_t(patch.interfaces[b])] = patch_id;
    for (int32_t v : ids) {
      const auto& p = jm.mesh.point(OpenMesh::VertexHandle(v));
      samples.points.emplace_back(p[0], p[1], p[2]);
      samples.ids.push_back(base + int32_t(s.sample_points.size()));
      piece.shared[size_t(v)] = samples.ids.back();
      s.sample_points.push_back(samples.points.back());
    }
  }
  piece.mesh = std::move(jm.mesh);
  return piece;
}

// Stage 7. junction_mesher=miq: every junction patch by Mixed-Integer Quadrangulation
// (core/junctions), in parallel; its boundary vertices become the samples of the tubes beside it.
// A patch the mesher cannot quadrangulate validly (or one over junction_max_faces) is, under
// junction_fallback=quads (the default), recombined into quads (junctions/recombine.h), whose
// boundary vertices become the samples just the same; where that fails too, or under
// junction_fallback=triangles, the patch keeps its triangles (and its interfaces' polygons); under
// junction_fallback=fail the job fails, naming the patch and why.
// junction_mesher=triangles keeps every junction's and endpoint's conditioned triangles.
nlohmann::json run_junctions(State& s, const StageContext& ctx, Artifact& artifact) {
  const auto& seg = s.segmentation;
  s.interface_samples.assign(seg.interfaces.size(), {});
  s.interface_patch.assign(seg.interfaces.size(), -1);
  s.sample_points.clear();
  int64_t faces = 0;
  artifact.kind = Artifact::Kind::kMesh;
  if (s.params.junction_mesher == JunctionMesher::kTriangles) {
    int64_t junctions = 0;
    for (size_t i = 0; i < seg.segments.size(); ++i) {
      ctx.cancel.throw_if_cancelled("junctions");
      if (seg.segments[i].kind == segmentation::Kind::kTube) continue;
      keep_triangles(s, {int32_t(i)}, faces);
      ++junctions;
    }
    artifact.mesh = pieces_soup(s.pieces, false);
    return {{"mesher", "triangles"}, {"junctions", junctions}, {"faces", faces}};
  }

  auto patches = junction_patches(seg);
  junctions::JunctionOptions options;
  options.target_edge_length = s.target_edge_length;
  const junctions::RecombineOptions recombine = recombine_options(s);
  // The conditioned triangles, for the surface around each recombined patch (its decimation's
  // obstacles): within 4h of the patch's box, outside the patch.
  std::vector<std::array<Eigen::Vector3d, 3>> triangles;
  triangles.reserve(seg.mesh.n_faces());
  for (auto f : seg.mesh.faces()) {
    auto& t = triangles.emplace_back();
    size_t k = 0;
    for (auto v : seg.mesh.fv_range(f))
      if (k < 3) t[k++] = Eigen::Vector3d(seg.mesh.point(v).data());
  }
  const auto around = [&](const JunctionPatch& patch) {
    std::vector<char> in_patch(seg.segments.size(), 0);
    for (const int32_t g : patch.segments) in_patch[size_t(g)] = 1;
    Eigen::AlignedBox3d box;
    for (auto v : patch.mesh.vertices()) box.extend(Eigen::Vector3d(patch.mesh.point(v).data()));
    box.min().array() -= 4 * s.target_edge_length;
    box.max().array() += 4 * s.target_edge_length;
    auto near = std::make_shared<std::vector<std::array<Eigen::Vector3d, 3>>>();
    for (size_t f = 0; f < triangles.size(); ++f) {
      if (in_patch[size_t(seg.face_segment[f])]) continue;
      Eigen::AlignedBox3d b;
      for (const auto& c : triangles[f]) b.extend(c);
      if (b.intersects(box)) near->push_back(triangles[f]);
    }
    return std::shared_ptr<const std::vector<std::array<Eigen::Vector3d, 3>>>(std::move(near));
  };
  std::vector<junctions::JunctionMesh> meshed(patches.size());
  std::vector<std::string> miq_failure(patches.size());  // why MIQ did not mesh it, if not
  std::mutex progress_mutex;
  size_t done = 0;
  // Why MIQ's result for patch i cannot be used, or empty.
  auto miq = [&](size_t i) -> std::string {
    const auto patch_faces = int64_t(patches[i].mesh.n_faces());
    if (patch_faces > s.params.junction_max_faces)
      return "a patch of " + std::to_string(patch_faces) + " triangles is over junction_max_faces=" +
             std::to_string(s.params.junction_max_faces);
    try {
      meshed[i] = junctions::mesh_junction(patches[i].mesh, patches[i].loops, options);
    } catch (const Error& e) {
      return e.message();
    } catch (const std::exception& e) {
      return e.what();
    }
    if (!meshed[i].failure.empty()) return meshed[i].failure;
    // The final mesh's own test (mesh::report: a corner with scaled Jacobian <= 0 against the
    // quad's Newell normal) also catches a concave quad, which mesh_junction's check against the
    // patch normal lets through.
    const auto inverted = mesh::report(mesh::to_soup(meshed[i].mesh), nullptr, {false}).inverted_faces;
    if (inverted > 0)
      return std::to_string(inverted) + " quads are concave or inverted (a corner's scaled "
             "Jacobian <= 0 against the quad's normal)";
    return {};
  };
  // Largest patches first: a patch as large as AVM's nidus takes most of the stage, and started
  // last it would run alone after the others.
  std::vector<size_t> by_size(patches.size());
  std::iota(by_size.begin(), by_size.end(), size_t(0));
  std::stable_sort(by_size.begin(), by_size.end(), [&](size_t a, size_t b) {
    return patches[a].mesh.n_faces() > patches[b].mesh.n_faces();
  });
  // Each worker takes the largest patch left (an atomic counter over by_size), so the nidus runs
  // on one thread while the others share the rest. (A parallel_for over by_size halved the range
  // instead: AVM's junction stage 9.36 s median against 8.25 s, 6 runs each, alternated.) The
  // patches are independent: the result is the same for any schedule.
  std::atomic<size_t> next{0};
  auto body = [&] {
    for (size_t r; (r = next.fetch_add(1)) < patches.size();) {
      const size_t i = by_size[r];
      if (ctx.cancel.cancelled()) return;
      miq_failure[i] = miq(i);
      if (!miq_failure[i].empty()) {
        meshed[i].failure = miq_failure[i];  // MIQ's stats (its seconds) stay for the report
        const double miq_seconds = meshed[i].stats.seconds;
        const double miq_solve_seconds = meshed[i].stats.parametrisation_seconds;
        const auto patch_faces = int64_t(patches[i].mesh.n_faces());
        if (s.params.junction_fallback == JunctionFallback::kQuads &&
            patch_faces > s.params.recombine_max_faces) {
          meshed[i].failure += "; not recombined into quads: over recombine_max_faces=" +
                               std::to_string(s.params.recombine_max_faces);
        } else if (s.params.junction_fallback == JunctionFallback::kQuads) {
          try {
            junctions::RecombineOptions o = recombine;
            o.obstacles = around(patches[i]);
            meshed[i] = junctions::recombine_junction(patches[i].mesh, patches[i].loops, o);
            if (!meshed[i].failure.empty())
              meshed[i].failure = miq_failure[i] + "; recombined quads: " + meshed[i].failure;
          } catch (const Error& e) {
            meshed[i].failure = miq_failure[i] + "; recombined quads: " + e.message();
          }
          meshed[i].stats.first_failure = miq_failure[i];
          meshed[i].stats.seconds += miq_seconds;  // the patch's whole time, MIQ's try included
          meshed[i].stats.parametrisation_seconds = miq_solve_seconds;
        }
      }
      std::lock_guard lock(progress_mutex);
      ctx.progress(double(++done) / double(patches.size()), "junctions");
    }
  };
  const auto run_workers = [&] {
    tbb::task_group workers;
    for (int t = 0; t < tbb::this_task_arena::max_concurrency(); ++t) workers.run(body);
    workers.wait();
  };
  if (ctx.threads > 0) {
    tbb::task_arena arena(ctx.threads);
    arena.execute(run_workers);
  } else {
    run_workers();
  }
  ctx.cancel.throw_if_cancelled("junctions");

  int64_t quads = 0, singularities = 0, merged = 0;
  double seconds = 0, hausdorff = 0;
  nlohmann::json kept = nlohmann::json::array(), recombined = nlohmann::json::array();
  int64_t irregular = 0;  // of the recombined patches
  std::vector<std::pair<size_t, int32_t>> meshed_patch;  // (patches index, miq_patches entry)
  for (size_t i = 0; i < patches.size(); ++i) {
    const auto& patch = patches[i];
    std::string name = patch.segments.size() > 1 ? "junction segments " : "junction segment ";
    for (size_t g = 0; g < patch.segments.size(); ++g)
      name.append(g ? "+" : "").append(std::to_string(patch.segments[g]));
    const std::string& failure = meshed[i].failure;
    if (patch.segments.size() > 1) merged += int64_t(patch.segments.size()) - 1;
    if (!failure.empty()) {
      if (s.params.junction_fallback == JunctionFallback::kFail)
        throw InternalError("junctions", name + ": " + failure +
                                             " (--set junction_fallback=quads recombines such a "
                                             "junction's triangles into quads, =triangles keeps "
                                             "them)");
      spdlog::warn("junctions: {}: {}; kept as triangles", name, failure);
      kept.push_back({{"segments", patch.segments}, {"reason", failure}});
      keep_triangles(s, patch.segments, faces);
      continue;
    }
    auto& jm = meshed[i];
    if (jm.stats.mesher == "recombined") {
      spdlog::info("junctions: {}: {}; recombined into {} quads", name, miq_failure[i],
                   jm.stats.quads);
      recombined.push_back({{"segments", patch.segments},
                            {"reason", miq_failure[i]},
                            {"quads", jm.stats.quads},
                            {"irregular_vertices", jm.stats.irregular_vertices},
                            {"seconds", jm.stats.seconds}});
      irregular += jm.stats.irregular_vertices;
    }
    const auto patch_id = int32_t(s.miq_patches.size());
    s.miq_patches.push_back({.segments = patch.segments,
                             .interfaces = patch.interfaces,
                             .patch = nullptr,
                             .collapsed = jm.stats.collapses > 0,
                             .fallbacks = 0,
                             .crossed_at = {}});
    meshed_patch.emplace_back(i, patch_id);
    faces += int64_t(jm.mesh.n_faces());
    quads += jm.stats.quads;
    singularities += jm.stats.singularities;
    seconds += jm.stats.seconds;
    hausdorff = std::max(hausdorff, jm.stats.hausdorff);
    assembly::Piece piece = junction_piece(s, patch, patch_id, jm);
    s.pieces.push_back(std::move(piece));
  }
  // The slowest patches, for the budget (all junctions of a case in seconds, not minutes).
  std::vector<size_t> order(patches.size());
  std::iota(order.begin(), order.end(), size_t{0});
  std::sort(order.begin(), order.end(), [&](size_t a, size_t b) {
    return meshed[a].stats.seconds > meshed[b].stats.seconds;
  });
  nlohmann::json slowest = nlohmann::json::array();
  for (size_t i = 0; i < std::min<size_t>(order.size(), 5); ++i) {
    const auto& patch = patches[order[i]];
    slowest.push_back({{"segments", patch.segments},
                       {"interfaces", patch.interfaces.size()},
                       {"patch_faces", patch.mesh.n_faces()},
                       {"seconds", meshed[order[i]].stats.seconds},
                       {"parametrisation_seconds",
                        meshed[order[i]].stats.parametrisation_seconds}});
  }
  s.junction_hausdorff = hausdorff;
  if (s.params.junction_fallback == JunctionFallback::kQuads)
    for (const auto& [i, patch_id] : meshed_patch)
      s.miq_patches[size_t(patch_id)].patch = std::make_shared<JunctionPatch>(std::move(patches[i]));
  artifact.mesh = pieces_soup(s.pieces, false);
  return {{"mesher", "miq"},
          {"slowest", slowest},
          {"junctions", patches.size()},
          {"segments_merged", merged},
          {"faces", faces},
          {"quads", quads},
          {"singularities", singularities},
          {"hausdorff", hausdorff},
          {"mesher_seconds", seconds},
          {"recombined", recombined.size()},
          {"recombined_irregular_vertices", irregular},
          {"recombined_junctions", recombined},
          {"kept_as_triangles", kept.size()},
          {"kept_as_triangles_junctions", kept}};
}

// Inner vertices of a tube mesh whose valence is not 4 although none of their faces is a triangle,
// i.e. irregular vertices away from the transitions (the paper's tubes have none).
int64_t irregular_off_transitions(const PolyMesh& mesh) {
  int64_t count = 0;
  for (auto v : mesh.vertices()) {
    if (mesh.is_boundary(v) || mesh.valence(v) == 4) continue;
    bool at_transition = false;
    for (auto f : mesh.vf_range(v)) at_transition = at_transition || mesh.valence(f) != 4;
    count += !at_transition;
  }
  return count;
}

// A tube kept as its conditioned triangles (`tube`: its input to the tube mesher, `map` its vertices
// in the segmented mesh, `ids` the assembly ids of its samples per side). Where a junction beside
// it was meshed by MIQ (`conform` per side), that loop is rewritten to the junction's boundary
// vertices (mesh::conform_boundaries), so the two meet without T-junctions.
assembly::Piece triangles_tube_piece(const segmentation::Result& seg, int32_t segment,
                                     const tubes::Tube& tube, const std::vector<int32_t>& map,
                                     const std::array<std::vector<int32_t>, 2>& ids,
                                     const std::array<bool, 2>& conform) {
  if (!conform[0] && !conform[1]) return triangles_piece(seg, segment);
  std::vector<std::vector<int32_t>> loops;
  std::vector<std::vector<Eigen::Vector3d>> samples;
  std::vector<int32_t> sample_ids;
  for (int side = 0; side < 2; ++side) {
    if (!conform[size_t(side)]) continue;
    loops.push_back(side == 0 ? tube.left_loop : tube.right_loop);
    samples.push_back(side == 0 ? tube.left_samples : tube.right_samples);
    sample_ids.insert(sample_ids.end(), ids[size_t(side)].begin(), ids[size_t(side)].end());
  }
  mesh::ConformResult c;
  try {
    c = mesh::conform_boundaries(tube.mesh, loops, samples);
  } catch (const Error& e) {
    throw InternalError("tubes", "tube segment " + std::to_string(segment) +
                                     " has no valid quad mesh, and its triangles cannot be made to "
                                     "meet the junction beside it: " + e.message());
  }
  assembly::Piece piece;
  piece.segment = segment;
  piece.kind = int32_t(segmentation::Kind::kTube);
  piece.shared.assign(c.mesh.n_vertices(), -1);
  for (size_t v = 0; v < c.new_vertex.size(); ++v)
    if (c.new_vertex[v] >= 0) piece.shared[size_t(c.new_vertex[v])] = map[v];
  for (size_t i = 0; i < c.sample_vertex.size(); ++i)
    piece.shared[size_t(c.sample_vertex[i])] = sample_ids[i];
  for (auto v : c.mesh.vertices()) piece.mesh.add_vertex(c.mesh.point(v));
  for (auto f : c.mesh.faces()) {
    std::vector<OpenMesh::VertexHandle> corners;
    for (auto v : c.mesh.fv_range(f)) corners.emplace_back(v.idx());
    piece.mesh.add_face(corners);
  }
  return piece;
}

// The tube meshes of earlier rounds of stage 8, by segment and anisotropy, with the interface
// samples they were meshed for: the crossing rounds mesh every tube again, but a tube's mesh is a
// function of its segment (fixed), its samples (new only where a junction went back to its
// triangles) and the options, so the same input is not meshed twice.
class TubeCache {
 public:
  const tubes::TubeMesh* find(int32_t segment, double anisotropy, const tubes::Tube& in) const {
    const auto it = entries_.find({segment, anisotropy});
    if (it == entries_.end() || it->second.left != in.left_samples ||
        it->second.right != in.right_samples)
      return nullptr;
    return &it->second.mesh;
  }
  void put(int32_t segment, double anisotropy, const tubes::Tube& in, const tubes::TubeMesh& mesh) {
    entries_[{segment, anisotropy}] = {in.left_samples, in.right_samples, mesh};
  }

 private:
  struct Entry {
    std::vector<Eigen::Vector3d> left, right;
    tubes::TubeMesh mesh;
  };
  std::map<std::pair<int32_t, double>, Entry> entries_;
};

// Stage 8, one pass: each tube segment with its two interface loops. The samples on an interface
// are the MIQ junction's boundary vertices there (stage 7), or the loop's own vertices where the
// junction kept its triangles. A tube that has neither a valid quad mesh nor triangles that can
// meet its MIQ neighbours adds those neighbours' patches to `demote` (junction_fallback=triangles)
// and is left out of s.pieces; otherwise that is an InternalError. Tubes in `isotropic_tubes`
// crossed another piece at the chosen anisotropy and are meshed with rings e_target apart; those
// in `crossing_tubes` crossed another piece at anisotropy 1 too and keep their triangles.
nlohmann::json mesh_tube_pieces(State& s, const StageContext& ctx, std::vector<int32_t>& demote,
                                const std::set<int32_t>& isotropic_tubes,
                                const std::set<int32_t>& crossing_tubes, TubeCache& cache,
                                std::set<int32_t>& warned) {
  const auto& seg = s.segmentation;
  std::vector<tubes::Tube> inputs;
  std::vector<std::vector<int32_t>> maps;  // per tube: its vertices in the segmented mesh
  std::vector<std::array<std::vector<int32_t>, 2>> sample_ids;  // per tube and side: assembly ids
  std::vector<std::array<bool, 2>> conformed;  // per tube and side: samples from an MIQ junction
  std::vector<int32_t> segment_of;
  for (size_t i = 0; i < seg.segments.size(); ++i) {
    const auto& segment = seg.segments[i];
    if (segment.kind != segmentation::Kind::kTube) continue;
    tubes::Tube tube;
    std::vector<int32_t> map;
    tube.mesh = segmentation::extract(seg, int32_t(i), &map);
    const auto local = invert_map(map, seg.mesh.n_vertices());
    std::array<std::vector<int32_t>, 2> ids;
    std::array<bool, 2> from_junction{false, false};
    for (int side = 0; side < 2; ++side) {
      const int32_t k = segment.interfaces[size_t(side)];
      const auto& loop = seg.interfaces[size_t(k)].loop;
      auto& out = side == 0 ? tube.left_loop : tube.right_loop;
      if (local[size_t(loop[0])] < 0)
        throw InternalError("tubes", "tube segment " + std::to_string(i) +
                                         " does not hold its interface's vertices");
      out = boundary_loop(tube.mesh, local[size_t(loop[0])], "tubes");
      auto& samples = side == 0 ? tube.left_samples : tube.right_samples;
      const auto& given = s.interface_samples.empty() ? InterfaceSamples{}
                                                      : s.interface_samples[size_t(k)];
      if (given.points.empty()) {
        for (int32_t v : out) {
          const auto& p = tube.mesh.point(OpenMesh::VertexHandle(v));
          samples.emplace_back(p[0], p[1], p[2]);
          ids[size_t(side)].push_back(map[size_t(v)]);
        }
      } else {
        samples = given.points;
        ids[size_t(side)] = given.ids;
        from_junction[size_t(side)] = true;
        if (!same_direction(out, loop, local)) {
          std::reverse(samples.begin(), samples.end());
          std::reverse(ids[size_t(side)].begin(), ids[size_t(side)].end());
        }
      }
    }
    tube.length = segment.length;
    inputs.push_back(std::move(tube));
    maps.push_back(std::move(map));
    sample_ids.push_back(std::move(ids));
    conformed.push_back(from_junction);
    segment_of.push_back(int32_t(i));
  }
  tubes::Options o;
  o.target_edge_length = s.target_edge_length;
  o.anisotropy = s.params.anisotropy;
  o.rotation_optimisation = s.params.rotation_optimisation;
  // Meshed in parallel where the cache has no mesh of the same input; one at a time below.
  std::vector<tubes::TubeMesh> meshed(inputs.size());
  {
    std::vector<tubes::Tube> fresh;
    std::vector<size_t> fresh_index;
    for (size_t t = 0; t < inputs.size(); ++t) {
      if (const auto* hit = cache.find(segment_of[t], o.anisotropy, inputs[t])) {
        meshed[t] = *hit;
        continue;
      }
      fresh.push_back(inputs[t]);
      fresh_index.push_back(t);
    }
    auto done = tubes::mesh_tubes(fresh, o, ctx);
    for (size_t i = 0; i < done.size(); ++i) {
      cache.put(segment_of[fresh_index[i]], o.anisotropy, fresh[i], done[i]);
      meshed[fresh_index[i]] = std::move(done[i]);
    }
  }
  const auto mesh_at = [&](size_t t, const tubes::Options& options) {
    if (const auto* hit = cache.find(segment_of[t], options.anisotropy, inputs[t])) return *hit;
    auto mesh = tubes::mesh_tube(inputs[t], options, ctx);
    cache.put(segment_of[t], options.anisotropy, inputs[t], mesh);
    return mesh;
  };
  int64_t quads = 0, triangles = 0, rings = 0, transitions = 0, kept = 0, irregular = 0;
  double before = 0, after = 0;            // quad-weighted sums: the mean over all tube quads
  double tube_before = 0, tube_after = 0;  // per-tube means summed: the mean over tubes
  int64_t meshed_tubes = 0;
  nlohmann::json kept_list = nlohmann::json::array();
  int64_t isotropic = 0, isotropic_for_crossings = 0;
  tubes::Options isotropic_options = o;  // rings e_target apart
  isotropic_options.anisotropy = 1;
  // The bound is tighter where every junction mesh is closer to its triangles than that: a tube
  // farther than all of them would set the mesh's Hausdorff distance alone (the tree phantom's
  // tube 13 at 0.21 mm, its junctions within 0.14 mm). Not below a quarter of an edge.
  constexpr double kMinDeviationBound = 0.25;  // × target edge length
  double max_deviation = s.params.tube_max_deviation * o.target_edge_length;
  if (max_deviation > 0 && s.junction_hausdorff > 0)
    max_deviation = std::min(max_deviation, std::max(s.junction_hausdorff,
                                                     kMinDeviationBound * o.target_edge_length));
  int64_t closer_rings = 0;  // tubes meshed again for their deviation
  double deviation = 0;      // the largest over the tube meshes handed on
  for (size_t t = 0; t < meshed.size(); ++t) {
    const auto& in = inputs[t];
    // A tube mesh with an inverted quad or faces that cross each other (a bend much sharper than
    // the ring spacing, a wall pinched by a touching vessel) is not handed on. It is meshed again
    // with rings e_target apart (anisotropy 1), which follows a sharp bend; if that is unusable
    // too, the tube keeps its conditioned triangles, and the stats name it.
    const bool crosses_another = crossing_tubes.count(segment_of[t]) > 0;
    bool isotropic_tube = false;
    if (!crosses_another && o.anisotropy > 1 && isotropic_tubes.count(segment_of[t])) {
      meshed[t] = mesh_at(t, isotropic_options);
      isotropic_tube = true;
      ++isotropic_for_crossings;
    }
    // The mesher's own counts of the output's defects (the same tests as mesh::report).
    const auto unusable = [&](const tubes::TubeStats& st) {
      return crosses_another || st.inverted_faces > 0 || st.degenerate_faces > 0 ||
             st.self_intersections > 0;
    };
    if (unusable(meshed[t].stats) && !crosses_another && !isotropic_tube && o.anisotropy > 1) {
      auto again = mesh_at(t, isotropic_options);
      if (!unusable(again.stats)) {
        meshed[t] = std::move(again);
        ++isotropic;
        isotropic_tube = true;
      }
    }
    // Rings s·h apart cut across a bend or a bulge shorter than that (AVM's tube 114: 1.34 mm,
    // 1.9 h, from its triangles at s = 3). Such a tube is meshed again at s/2, then 1; the first
    // within tube_max_deviation·h is kept, else the closest usable one.
    if (max_deviation > 0 && !unusable(meshed[t].stats) && !isotropic_tube &&
        meshed[t].stats.deviation > max_deviation) {
      const double first = meshed[t].stats.deviation;
      double tried = o.anisotropy;
      for (const double anisotropy : {std::max(1.0, 0.5 * o.anisotropy), 1.0}) {
        if (anisotropy >= tried) continue;
        tried = anisotropy;
        tubes::Options closer = o;
        closer.anisotropy = anisotropy;
        auto again = mesh_at(t, closer);
        if (unusable(again.stats) || !(again.stats.deviation < meshed[t].stats.deviation))
          continue;
        meshed[t] = std::move(again);
        if (meshed[t].stats.deviation <= max_deviation) break;
      }
      if (meshed[t].stats.deviation < first) {
        ++closer_rings;
        spdlog::debug("tubes: tube segment {} {:.3g} mm from its triangles at s = {:g}, {:.3g} mm "
                      "with closer rings", segment_of[t], first, o.anisotropy,
                      meshed[t].stats.deviation);
      }
    }
    if (!unusable(meshed[t].stats)) deviation = std::max(deviation, meshed[t].stats.deviation);
    if (unusable(meshed[t].stats)) {
      const auto& check = meshed[t].stats;
      // Once per tube: the crossing check's later rounds mesh the same tubes again.
      const auto level = warned.insert(segment_of[t]).second ? spdlog::level::warn
                                                              : spdlog::level::debug;
      if (crosses_another) {
        spdlog::log(level, "tubes: tube segment {} crosses another piece; kept as triangles",
                    segment_of[t]);
      } else {
        spdlog::log(level, "tubes: tube segment {} has {} inverted, {} degenerate and {} crossing "
                    "faces; kept as triangles", segment_of[t], check.inverted_faces,
                    check.degenerate_faces, meshed[t].stats.self_intersections);
      }
      kept_list.push_back({{"segment", segment_of[t]},
                           {"inverted_faces", check.inverted_faces},
                           {"degenerate_faces", check.degenerate_faces},
                           {"self_intersecting_pairs", meshed[t].stats.self_intersections},
                           {"crosses_another_piece", crosses_another}});
      try {
        s.pieces.push_back(triangles_tube_piece(seg, segment_of[t], in, maps[t], sample_ids[t],
                                                conformed[t]));
      } catch (const InternalError& e) {
        if (s.params.junction_fallback == JunctionFallback::kFail) throw;
        spdlog::warn("{}; its MIQ neighbours keep their triangles", e.message());
        const auto& interfaces = seg.segments[size_t(segment_of[t])].interfaces;
        for (int side = 0; side < 2; ++side)
          if (conformed[t][size_t(side)])
            demote.push_back(s.interface_patch[size_t(interfaces[size_t(side)])]);
      }
      ++kept;
      continue;
    }
    assembly::Piece piece;
    piece.segment = segment_of[t];
    piece.kind = 0;
    if (meshed[t].mesh.n_vertices() < in.left_samples.size() + in.right_samples.size())
      throw InternalError("tubes", "the mesh of tube segment " + std::to_string(segment_of[t]) +
                                       " lacks its interface samples");
    piece.shared.assign(meshed[t].mesh.n_vertices(), -1);
    const size_t n_l = in.left_samples.size();
    for (size_t i = 0; i < n_l; ++i) piece.shared[i] = sample_ids[t][0][i];
    for (size_t j = 0; j < in.right_samples.size(); ++j)
      piece.shared[n_l + j] = sample_ids[t][1][j];
    const auto& st = meshed[t].stats;
    irregular += irregular_off_transitions(meshed[t].mesh);
    quads += st.quads;
    triangles += st.triangles;
    rings += st.rings;
    transitions += st.transitions;
    before += st.angle_deviation_before * double(st.quads);
    after += st.angle_deviation_after * double(st.quads);
    tube_before += st.angle_deviation_before;
    tube_after += st.angle_deviation_after;
    ++meshed_tubes;
    piece.mesh = std::move(meshed[t].mesh);
    s.pieces.push_back(std::move(piece));
  }
  const double nq = double(std::max<int64_t>(quads, 1));
  const double nt = double(std::max<int64_t>(meshed_tubes, 1));
  return {{"tubes", meshed.size()},
          {"kept_as_triangles", kept},
          {"kept_as_triangles_segments", kept_list},
          {"remeshed_isotropic", isotropic},
          {"remeshed_isotropic_for_crossings", isotropic_for_crossings},
          {"remeshed_for_deviation", closer_rings},
          {"deviation_max", deviation},
          {"quads", quads},
          {"triangles", triangles},
          {"rings", rings},
          {"transitions", transitions},
          {"irregular_vertices_off_transitions", irregular},
          {"target_edge_length", o.target_edge_length},
          {"anisotropy", o.anisotropy},
          {"angle_deviation_before", before / nq},
          {"angle_deviation_after", after / nq},
          {"angle_deviation_before_per_tube", tube_before / nt},
          {"angle_deviation_after_per_tube", tube_after / nt}};
}

// The re-meshed pieces (MIQ junctions, quad tubes) that cross another piece of the assembled
// surface. The conditioned surface does not cross itself, so a crossing needs a re-meshed piece;
// where both are, both are named. Pieces are told apart by whether they have vertices of their
// own: conditioned triangles share every vertex with the segmented mesh or the samples.
struct Crossings {
  std::set<int32_t> tubes;    // tube segments
  std::set<int32_t> patches;  // miq_patches entries
  // The patches to put back to their triangles first: those crossing a tube or triangles, and of
  // two re-meshed patches that cross each other the one with fewer faces (the AVM nidus, 185k
  // triangles, crossed a cap of a few hundred: the cap alone goes back). The next round checks
  // again, and a patch still crossing goes back then.
  std::set<int32_t> first_patches;
  // Per patch, the centroids of the crossing faces it was found in this time (both faces of
  // each pair), for its quad fallbacks.
  std::map<int32_t, std::vector<Eigen::Vector3d>> crossed_at;
  int64_t pairs = 0;
};
// What the last crossing check saw, so the next one tests only the pieces that changed since:
// per piece (kind, segment) a 64-bit hash of its vertices and faces, and the crossing face pairs
// as the pieces they lie in (one entry per pair). Pairs between unchanged pieces stand.
struct CrossingMemo {
  using Key = std::pair<int32_t, int32_t>;  // (kind, segment)
  std::map<Key, uint64_t> hash;
  std::vector<std::pair<Key, Key>> pairs;
  bool valid = false;
};

Crossings crossing_pieces(const State& s, CrossingMemo& memo) {
  PolygonSoup soup;
  for (auto v : s.segmentation.mesh.vertices()) {
    const auto& p = s.segmentation.mesh.point(v);
    soup.points.emplace_back(p[0], p[1], p[2]);
  }
  soup.points.insert(soup.points.end(), s.sample_points.begin(), s.sample_points.end());
  std::vector<int32_t> piece_of;  // per face
  std::vector<char> remeshed(s.pieces.size(), 0);
  std::vector<CrossingMemo::Key> key(s.pieces.size());
  std::map<CrossingMemo::Key, uint64_t> hash;
  const auto mix = [](uint64_t h, uint64_t x) {  // FNV-1a over the 8 bytes of x
    for (int i = 0; i < 8; ++i) h = (h ^ ((x >> (8 * i)) & 0xff)) * 0x100000001b3ULL;
    return h;
  };
  bool unique_keys = true;
  for (size_t k = 0; k < s.pieces.size(); ++k) {
    const auto& piece = s.pieces[k];
    key[k] = {piece.kind, piece.segment};
    uint64_t h = 0xcbf29ce484222325ULL;
    std::vector<int32_t> id(piece.shared);
    for (auto& i : id) {
      if (i >= 0) {
        h = mix(h, uint64_t(uint32_t(i)));
        continue;
      }
      remeshed[k] = 1;
      i = int32_t(soup.points.size());
      const auto& p = piece.mesh.point(OpenMesh::VertexHandle(int(&i - id.data())));
      soup.points.emplace_back(p[0], p[1], p[2]);
      for (int a = 0; a < 3; ++a) h = mix(h, std::bit_cast<uint64_t>(double(p[a])));
    }
    for (auto f : piece.mesh.faces()) {
      std::vector<int32_t> face;
      for (auto v : piece.mesh.fv_range(f)) {
        face.push_back(id[size_t(v.idx())]);
        h = mix(h, uint64_t(uint32_t(v.idx())));
      }
      h = mix(h, ~uint64_t(0));  // end of face
      soup.faces.push_back(std::move(face));
      piece_of.push_back(int32_t(k));
    }
    unique_keys &= hash.emplace(key[k], h).second;
  }
  std::map<int32_t, int32_t> patch_of_segment;  // an MIQ piece carries its patch's first segment
  for (size_t p = 0; p < s.miq_patches.size(); ++p)
    patch_of_segment[s.miq_patches[p].segments[0]] = int32_t(p);
  Crossings c;
  const auto blame = [&](size_t k) {  // a crossing pair lies in piece k
    if (!remeshed[k]) return;
    const auto& piece = s.pieces[k];
    if (piece.kind == int32_t(segmentation::Kind::kTube)) {
      c.tubes.insert(piece.segment);
    } else if (const auto it = patch_of_segment.find(piece.segment);
               it != patch_of_segment.end()) {
      c.patches.insert(it->second);
    }
  };
  const auto patch_of_piece = [&](size_t k) {  // its miq_patches entry if re-meshed, else -1
    const auto& piece = s.pieces[k];
    if (!remeshed[k] || piece.kind == int32_t(segmentation::Kind::kTube)) return -1;
    const auto it = patch_of_segment.find(piece.segment);
    return it == patch_of_segment.end() ? -1 : it->second;
  };
  const auto note = [&](size_t ka, size_t kb) {  // a crossing pair between pieces ka and kb
    blame(ka);
    blame(kb);
    const int32_t pa = patch_of_piece(ka), pb = patch_of_piece(kb);
    if (pa >= 0 && pb >= 0 && pa != pb) {
      const auto fa = s.pieces[ka].mesh.n_faces(), fb = s.pieces[kb].mesh.n_faces();
      c.first_patches.insert(fa < fb || (fa == fb && pa < pb) ? pa : pb);
      return;
    }
    if (pa >= 0) c.first_patches.insert(pa);
    if (pb >= 0) c.first_patches.insert(pb);
  };
  std::vector<std::pair<CrossingMemo::Key, CrossingMemo::Key>> pairs;
  std::vector<std::pair<int32_t, int32_t>> found;
  if (memo.valid && unique_keys) {
    std::vector<char> changed(s.pieces.size(), 0);
    std::map<CrossingMemo::Key, size_t> index_of;
    for (size_t k = 0; k < s.pieces.size(); ++k) {
      const auto it = memo.hash.find(key[k]);
      changed[k] = it == memo.hash.end() || it->second != hash[key[k]];
      index_of[key[k]] = k;
    }
    for (const auto& [a, b] : memo.pairs) {
      const auto ia = index_of.find(a), ib = index_of.find(b);
      if (ia == index_of.end() || ib == index_of.end() || changed[ia->second] ||
          changed[ib->second])
        continue;
      pairs.emplace_back(a, b);
      note(ia->second, ib->second);
    }
    std::vector<char> focus(soup.faces.size());
    for (size_t f = 0; f < focus.size(); ++f) focus[f] = changed[size_t(piece_of[f])];
    found = mesh::self_intersecting_pairs(soup, focus);
  } else {
    found = mesh::self_intersecting_pairs(soup);
  }
  // Where the first crossings are, for the debug log.
  if (spdlog::should_log(spdlog::level::debug)) {
    for (size_t i = 0; i < std::min<size_t>(found.size(), 6); ++i) {
      const auto [fa, fb] = found[i];
      const auto& pa = soup.points[size_t(soup.faces[size_t(fa)][0])];
      const auto& qa = s.pieces[size_t(piece_of[size_t(fa)])];
      const auto& qb = s.pieces[size_t(piece_of[size_t(fb)])];
      spdlog::debug("tubes: crossing at ({:.2f}, {:.2f}, {:.2f}) mm: {} segment {} ({}) and {} "
                    "segment {} ({})", pa.x(), pa.y(), pa.z(), qa.kind, qa.segment,
                    remeshed[size_t(piece_of[size_t(fa)])] ? "re-meshed" : "triangles",
                    qb.kind, qb.segment,
                    remeshed[size_t(piece_of[size_t(fb)])] ? "re-meshed" : "triangles");
    }
  }
  const auto centroid = [&](int32_t f) {
    Eigen::Vector3d sum = Eigen::Vector3d::Zero();
    for (const int32_t v : soup.faces[size_t(f)]) sum += soup.points[size_t(v)];
    return Eigen::Vector3d(sum / double(soup.faces[size_t(f)].size()));
  };
  for (const auto& [a, b] : found) {
    const auto ka = size_t(piece_of[size_t(a)]), kb = size_t(piece_of[size_t(b)]);
    pairs.emplace_back(key[ka], key[kb]);
    note(ka, kb);
    for (const size_t k : {ka, kb})
      if (const int32_t p = remeshed[k] ? patch_of_piece(k) : -1; p >= 0)
        for (const int32_t f : {a, b}) c.crossed_at[p].push_back(centroid(f));
  }
  c.pairs = int64_t(pairs.size());
  memo.hash = std::move(hash);
  memo.pairs = std::move(pairs);
  memo.valid = unique_keys;
  return c;
}

// Stage 8. Tubes meet the MIQ junctions at their boundary vertices. Where a tube can do that
// neither as quads nor as conformed triangles (junction_fallback=triangles), the junctions beside
// it go back to their triangles, and the tubes are meshed again with those interfaces' polygons.
// Then the re-meshed pieces are checked against each other and against the conditioned ones
// (vessels lying against each other, a tube's chord cutting into its neighbour junction): a tube
// that crosses another piece keeps its triangles, and so, under junction_fallback=triangles, does
// an MIQ junction; the tubes are meshed again, for at most kCrossingRounds rounds. A tube that
// crosses another piece is first meshed again with rings e_target apart (anisotropy 1), which
// follow the wall more closely than chords s·e_target long; only if it still crosses does it keep
// its triangles.
nlohmann::json run_tubes(State& s, const StageContext& ctx, Artifact& artifact) {
  // Every round that does not end the loop moves a tube to isotropic rings or to its triangles,
  // or a junction to its triangles, so the loop ends by itself; the bound only caps its time.
  // (4 was too few on AVM: the junctions demoted in round 3 left a tube crossing their
  // triangles, re-meshed in round 4 and never checked again.)
  constexpr int kCrossingRounds = 8;
  nlohmann::json demoted = nlohmann::json::array();
  nlohmann::json demoted_for_crossings = nlohmann::json::array();
  nlohmann::json recombined_again = nlohmann::json::array();
  nlohmann::json recombined_for_tubes = nlohmann::json::array();
  nlohmann::json flat_quads = nlohmann::json::array();
  std::set<int32_t> isotropic_tubes, crossing_tubes;
  TubeCache cache;
  std::set<int32_t> warned_tubes;  // tubes whose fallback to triangles was logged as a warning
  CrossingMemo memo;
  int64_t crossing_pairs_found = 0;
  int rounds = 0;
  for (;;) {
    const size_t junction_pieces = s.pieces.size();  // stage 7's pieces come first
    std::vector<int32_t> demote;
    nlohmann::json stats =
        mesh_tube_pieces(s, ctx, demote, isotropic_tubes, crossing_tubes, cache, warned_tubes);
    bool crossing_demotion = false;
    if (demote.empty() && rounds < kCrossingRounds) {
      ctx.cancel.throw_if_cancelled("tubes");
      const auto checked = std::chrono::steady_clock::now();
      const Crossings c = crossing_pieces(s, memo);
      for (const auto& [p, points] : c.crossed_at) {
        auto& at = s.miq_patches[size_t(p)].crossed_at;
        at.insert(at.end(), points.begin(), points.end());
      }
      const std::chrono::duration<double> took = std::chrono::steady_clock::now() - checked;
      spdlog::debug("tubes: crossing check, round {}: {} pairs, {} tubes, {} patches, {:.2f} s",
                    rounds + 1, c.pairs, c.tubes.size(), c.patches.size(), took.count());
      if (rounds == 0) crossing_pairs_found = c.pairs;
      ++rounds;
      const size_t before = crossing_tubes.size() + isotropic_tubes.size();
      for (int32_t t : c.tubes) {
        if (s.params.anisotropy > 1 && isotropic_tubes.insert(t).second) continue;
        crossing_tubes.insert(t);
      }
      const bool changed = crossing_tubes.size() + isotropic_tubes.size() != before;
      // Junctions go back to their triangles only once the tubes have nothing left to try: a
      // junction that crossed a tube may not cross it once the tube is meshed again.
      if (s.params.junction_fallback != JunctionFallback::kFail && !changed)
        demote.assign(c.first_patches.begin(), c.first_patches.end());
      crossing_demotion = !demote.empty();
      if (!changed && demote.empty() && c.pairs > 0)
        spdlog::warn("tubes: {} crossing face pairs left between pieces that cannot fall back",
                     c.pairs);
      if (changed && demote.empty()) {
        s.pieces.resize(junction_pieces);
        continue;
      }
    }
    if (demote.empty()) {
      if (rounds == kCrossingRounds)
        spdlog::warn("tubes: the crossing check stopped after {} rounds; the assembly's report "
                     "counts any crossing left", kCrossingRounds);
      stats["junctions_kept_as_triangles_for_tubes"] = demoted;
      stats["junctions_kept_as_triangles_for_crossings"] = demoted_for_crossings;
      stats["junctions_recombined_on_their_triangles_for_crossings"] = recombined_again;
      stats["junctions_recombined_on_their_triangles_for_tubes"] = recombined_for_tubes;
      stats["junctions_flat_quads_for_crossings"] = flat_quads;
      stats["tubes_kept_as_triangles_for_crossings"] = crossing_tubes.size();
      stats["crossing_pairs_between_pieces"] = crossing_pairs_found;
      stats["crossing_check_rounds"] = rounds;
      for (auto& patch : s.miq_patches) patch.patch.reset();  // no fallback after this stage
      artifact.kind = Artifact::Kind::kMesh;
      artifact.mesh = pieces_soup(s.pieces, true);
      return stats;
    }
    s.pieces.resize(junction_pieces);
    std::sort(demote.begin(), demote.end());
    demote.erase(std::unique(demote.begin(), demote.end()), demote.end());
    for (int32_t p : demote) {
      auto& patch = s.miq_patches[size_t(p)];
      std::erase_if(s.pieces, [&](const assembly::Piece& piece) {
        return piece.segment == patch.segments[0] &&
               piece.kind != int32_t(segmentation::Kind::kTube);
      });
      for (int32_t k : patch.interfaces) {
        s.interface_samples[size_t(k)] = {};
        s.interface_patch[size_t(k)] = -1;
      }
      // Under junction_fallback=quads, quads before triangles. A patch whose quads cross another
      // piece is recombined on its own triangles with the vertices within 2h of where it crossed
      // left where the split put them, on those triangles (its quads were MIQ's, or were
      // recombined coarsely, on collapses or on its own triangles smoothed there); should that
      // cross again, its own triangles split without any smoothing, which cross nothing the
      // triangles would not. A patch that goes back for a tube that cannot meet it is recombined
      // on its own triangles once: the exact split keeps the patch's own interface vertices, which
      // the tube's triangles meet as they would the patch's triangles. (Before, only a patch whose
      // quads were on collapses got that; with close_notches=on AVM's tube 28 kept its triangles
      // beside two MIQ junctions, which went back to 13k triangles: quad ratio 0.947. Now 0.985.)
      bool quads_again = false;
      const int fallbacks = crossing_demotion ? 2 : 1;
      while (!quads_again && patch.patch && patch.fallbacks < fallbacks) {
        const bool flat = ++patch.fallbacks == 2;
        junctions::RecombineOptions o = recombine_options(s);
        o.collapse_fallback = false;
        o.decimate_large = false;
        o.coarse_max_faces = 0;
        if (flat) o.smoothing_iterations = 0;
        if (crossing_demotion) {
          o.rest_near = patch.crossed_at;
          o.rest_radius = 2 * s.target_edge_length;
        }
        junctions::JunctionMesh jm;
        try {
          jm = junctions::recombine_junction(patch.patch->mesh, patch.patch->loops, o);
        } catch (const Error& e) {
          jm.failure = e.message();
        }
        if (jm.failure.empty()) {
          s.pieces.push_back(junction_piece(s, *patch.patch, p, jm));
          auto& named = flat                ? flat_quads
                        : crossing_demotion ? recombined_again
                                            : recombined_for_tubes;
          named.push_back(patch.segments);
          spdlog::info("tubes: junction segment {}: {} {}, {} quads", patch.segments[0],
                       flat ? "flat quads on its own triangles" : "quads on its own triangles",
                       crossing_demotion ? "for crossings" : "for a tube beside it",
                       s.pieces.back().mesh.n_faces());
          quads_again = true;
          continue;
        }
        spdlog::debug("tubes: junction segment {}: {} quads failed: {}", patch.segments[0],
                      flat ? "flat" : "recombined", jm.failure);
      }
      if (quads_again) continue;
      patch.patch.reset();
      int64_t faces = 0;
      keep_triangles(s, patch.segments, faces);
      (crossing_demotion ? demoted_for_crossings : demoted).push_back(patch.segments);
    }
  }
}

// Stage 9: one mesh, checked, with its quality report against the conditioned surface.
nlohmann::json run_assembly(State& s, const StageContext& ctx, Artifact& artifact) {
  std::vector<Eigen::Vector3d> points;
  points.reserve(s.segmentation.mesh.n_vertices());
  for (auto v : s.segmentation.mesh.vertices()) {
    const auto& p = s.segmentation.mesh.point(v);
    points.emplace_back(p[0], p[1], p[2]);
  }
  points.insert(points.end(), s.sample_points.begin(), s.sample_points.end());
  std::sort(s.pieces.begin(), s.pieces.end(),
            [](const auto& a, const auto& b) { return a.segment < b.segment; });
  assembly::Options options;
  options.follow_distance = s.params.follow_distance * s.target_edge_length;
  auto r = assembly::run(points, s.pieces, *s.conditioned_soup, options, ctx);
  s.final_report = r.report;
  s.mesh = std::make_shared<PolygonSoup>(std::move(r.mesh));
  artifact.kind = Artifact::Kind::kMesh;
  artifact.mesh = s.mesh;
  nlohmann::json stats = assembly::to_json(r.stats);
  stats["genus"] = r.report.genus.value_or(-1);
  stats["angle_deviation_mean"] = r.report.angle_deviation_mean;
  stats["inverted_faces"] = r.report.inverted_faces;
  stats["self_intersections"] = r.report.self_intersections;
  if (r.report.distance) {
    stats["hausdorff"] = r.report.distance->hausdorff;
    stats["mean_distance"] = r.report.distance->mean_to_ref;
  }
  return stats;
}

const std::vector<Stage>& stages() {
  static const std::vector<Stage> table = {
      {"volume", run_volume},
      {"levelset", run_levelset},
      {"isosurface", run_isosurface},
      {"conditioning", run_conditioning},
      {"skeleton", run_skeleton},
      {"segmentation", run_segmentation},
      {"junctions", run_junctions},
      {"tubes", run_tubes},
      {"assembly", run_assembly},
  };
  return table;
}

int stage_index(const std::string& name) {
  const auto& table = stages();
  for (size_t i = 0; i < table.size(); ++i)
    if (name == table[i].name) return static_cast<int>(i);
  return -1;
}

bool is_surface_file(const std::filesystem::path& path) {
  std::string ext = path.extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), ::tolower);
  return ext == ".stl" || ext == ".ply" || ext == ".obj" || ext == ".off" || ext == ".vtp";
}

}  // namespace

std::vector<std::string> stage_names() {
  std::vector<std::string> names;
  for (const auto& s : stages()) names.emplace_back(s.name);
  return names;
}

Result run(const Input& input, const Params& params, const RunOptions& options,
           const Callbacks& callbacks, const CancelToken& cancel) {
  validate(params);
  const auto names = stage_names();
  if (!options.until.empty() && std::find(names.begin(), names.end(), options.until) == names.end()) {
    std::string valid;
    for (const auto& n : names) valid += (valid.empty() ? "" : ", ") + n;
    throw InvalidInput("pipeline", "unknown stage '" + options.until + "' (stages: " + valid + ")");
  }
  // A triangle surface (a segmentation made elsewhere) enters at stage 4; stages keep their
  // numbers, so its first artifact is still 04-conditioning.
  const bool surface_input = !input.volume && is_surface_file(input.path);
  const int first = surface_input ? stage_index("conditioning") : 0;
  if (surface_input && !options.until.empty() && stage_index(options.until) < first)
    throw InvalidInput("pipeline", "surface input " + input.path.string() +
                                       " enters at stage 4 (conditioning); --until " +
                                       options.until + " ends before it");
  State state(input, params);
  Result result;
  const int count = static_cast<int>(stages().size());
  for (int n = first; n < count; ++n) {
    const Stage& stage = stages()[n];
    cancel.throw_if_cancelled(stage.name);
    if (callbacks.stage_started) callbacks.stage_started(stage.name, n + 1, count);
    StageContext ctx;
    ctx.cancel = cancel;
    ctx.threads = params.threads;
    if (callbacks.progress) {
      const std::string name = stage.name;
      ctx.progress = [&callbacks, name](double f, std::string_view m) {
        callbacks.progress(name, f, m);
      };
    }
    Artifact artifact;
    artifact.stage = stage.name;
    artifact.number = n + 1;
    const auto start = std::chrono::steady_clock::now();
    const double cpu_start = cpu_seconds();
    nlohmann::json stats = stage.run(state, ctx, artifact);
    StageReport report;
    report.name = stage.name;
    report.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    report.cpu_seconds = cpu_seconds() - cpu_start;
    report.peak_rss_bytes = peak_rss_bytes();
    report.stats = std::move(stats);
    spdlog::info("{}: {:.3f} s", stage.name, report.seconds);
    if (callbacks.stage_finished) callbacks.stage_finished(report);
    if (callbacks.artifact) callbacks.artifact(artifact);
    result.stages.push_back(std::move(report));
    result.last_stage = stage.name;
    if (stage.name == options.until) break;
  }
  result.mesh = state.mesh;
  nlohmann::json stage_list = nlohmann::json::array();
  for (const auto& s : result.stages)
    stage_list.push_back({{"name", s.name},
                          {"seconds", s.seconds},
                          {"cpu_seconds", s.cpu_seconds},
                          {"peak_rss_bytes", s.peak_rss_bytes},
                          {"stats", s.stats}});
  result.report = {{"input", state.input_json},
                   {"params", to_json(params)},
                   {"stages", stage_list},
                   {"result", nlohmann::json::object()}};
  if (state.final_report && result.last_stage == "assembly")
    result.report["result"] = mesh::to_json(*state.final_report);
  else if (result.mesh)
    result.report["result"] = mesh::to_json(mesh::report(*result.mesh));
  return result;
}

}  // namespace angiomesh::pipeline
