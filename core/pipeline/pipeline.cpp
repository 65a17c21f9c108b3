#include "angiomesh/pipeline/pipeline.h"

#include "angiomesh/assembly/assembly.h"
#include "angiomesh/conditioning/conditioning.h"
#include "angiomesh/isosurface/isosurface.h"
#include "angiomesh/levelset/levelset.h"
#include "angiomesh/mesh/io.h"
#include "angiomesh/mesh/report.h"
#include "angiomesh/segmentation/segmentation.h"
#include "angiomesh/skeleton/skeleton.h"
#include "angiomesh/tubes/tubes.h"
#include "angiomesh/util/error.h"
#include "angiomesh/volume/io.h"

#include <spdlog/spdlog.h>
#include <sys/resource.h>
#include <time.h>
#include <algorithm>
#include <chrono>
#include <optional>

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

// Everything the stages hand to each other within one run.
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
  arrival->data.resize(r.arrival.size());
  // The artifact is η clipped to 2t (unreached voxels too), enough to re-contour any level <= 2t.
  const float clip = static_cast<float>(2 * r.level);
  std::transform(r.arrival.begin(), r.arrival.end(), arrival->data.begin(),
                 [clip](float e) { return std::min(e, clip); });
  artifact.kind = Artifact::Kind::kVolume;
  artifact.volume = arrival;
  nlohmann::json seed_list = nlohmann::json::array();
  for (const auto& seed : r.seeds) seed_list.push_back({seed.x(), seed.y(), seed.z()});
  return {{"level", r.level},          {"level_rule", r.level_automatic ? "auto" : "given"},
          {"seeds", seed_list},        {"seed_rule", seed_rule},
          {"conquered_voxels", r.conquered}, {"blocked_voxels", r.blocked},
          {"cut_edges", r.cut_edges},  {"merges", r.merges},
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
  s.mesh = std::make_shared<PolygonSoup>(mesh::to_soup(s.conditioned));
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

// Stage 7. junction_mesher=triangles keeps each junction's and endpoint's conditioned triangles;
// every vertex stays the segmented mesh's own, so the tubes meet them at the interface vertices.
nlohmann::json run_junctions(State& s, const StageContext& ctx, Artifact& artifact) {
  if (s.params.junction_mesher != JunctionMesher::kTriangles)
    throw InvalidInput("junctions", "junction_mesher=miq is not available in this build; use "
                                    "junction_mesher=triangles");
  const auto& seg = s.segmentation;
  int64_t junctions = 0, faces = 0;
  for (size_t i = 0; i < seg.segments.size(); ++i) {
    ctx.cancel.throw_if_cancelled("junctions");
    if (seg.segments[i].kind == segmentation::Kind::kTube) continue;
    assembly::Piece piece = triangles_piece(seg, int32_t(i));
    faces += int64_t(piece.mesh.n_faces());
    ++junctions;
    s.pieces.push_back(std::move(piece));
  }
  artifact.kind = Artifact::Kind::kMesh;
  artifact.mesh = pieces_soup(s.pieces, false);
  return {{"mesher", "triangles"}, {"junctions", junctions}, {"faces", faces}};
}

// The boundary loop of `mesh` through vertex `start`, in the direction of its boundary halfedges.
std::vector<int32_t> boundary_loop(const TriMesh& mesh, int32_t start) {
  OpenMesh::HalfedgeHandle h;
  for (auto out : mesh.voh_range(OpenMesh::VertexHandle(start)))
    if (mesh.is_boundary(out)) h = out;
  if (!h.is_valid()) throw InternalError("tubes", "an interface vertex is not on the tube's boundary");
  std::vector<int32_t> loop;
  for (auto g = h;; g = mesh.next_halfedge_handle(g)) {
    loop.push_back(mesh.from_vertex_handle(g).idx());
    if (mesh.next_halfedge_handle(g) == h || loop.size() > mesh.n_vertices())
      break;
  }
  return loop;
}

// Stage 8. Each tube segment with its two interface loops; the samples are the loops' vertices
// (the junctions are triangles, so the interfaces keep the cut's vertices).
nlohmann::json run_tubes(State& s, const StageContext& ctx, Artifact& artifact) {
  const auto& seg = s.segmentation;
  std::vector<tubes::Tube> inputs;
  std::vector<std::vector<int32_t>> maps;  // per tube: its vertices in the segmented mesh
  std::vector<int32_t> segment_of;
  for (size_t i = 0; i < seg.segments.size(); ++i) {
    const auto& segment = seg.segments[i];
    if (segment.kind != segmentation::Kind::kTube) continue;
    tubes::Tube tube;
    std::vector<int32_t> map;
    tube.mesh = segmentation::extract(seg, int32_t(i), &map);
    std::vector<int32_t> local_of(size_t(*std::max_element(map.begin(), map.end())) + 1, -1);
    for (size_t v = 0; v < map.size(); ++v) local_of[size_t(map[v])] = int32_t(v);
    for (int side = 0; side < 2; ++side) {
      const auto& loop = seg.interfaces[size_t(segment.interfaces[size_t(side)])].loop;
      auto& out = side == 0 ? tube.left_loop : tube.right_loop;
      if (size_t(loop[0]) >= local_of.size() || local_of[size_t(loop[0])] < 0)
        throw InternalError("tubes", "tube segment " + std::to_string(i) +
                                         " does not hold its interface's vertices");
      out = boundary_loop(tube.mesh, local_of[size_t(loop[0])]);
      auto& samples = side == 0 ? tube.left_samples : tube.right_samples;
      for (int32_t v : out) {
        const auto& p = tube.mesh.point(OpenMesh::VertexHandle(v));
        samples.emplace_back(p[0], p[1], p[2]);
      }
    }
    tube.length = segment.length;
    inputs.push_back(std::move(tube));
    maps.push_back(std::move(map));
    segment_of.push_back(int32_t(i));
  }
  tubes::Options o;
  o.target_edge_length = s.target_edge_length;
  o.anisotropy = s.params.anisotropy;
  o.rotation_optimisation = s.params.rotation_optimisation;
  auto meshed = tubes::mesh_tubes(inputs, o, ctx);
  int64_t quads = 0, triangles = 0, rings = 0, transitions = 0, kept = 0;
  double before = 0, after = 0;
  nlohmann::json kept_list = nlohmann::json::array();
  for (size_t t = 0; t < meshed.size(); ++t) {
    const auto& in = inputs[t];
    // A tube mesh with an inverted quad (a bend much sharper than the ring spacing, a wall pinched
    // by a touching vessel) is not handed on: that tube keeps its conditioned triangles, and the
    // stats name it.
    const auto check = mesh::report(mesh::to_soup(meshed[t].mesh), nullptr, {false});
    if (check.inverted_faces > 0 || check.degenerate_faces > 0) {
      spdlog::warn("tubes: tube segment {} has {} inverted and {} degenerate faces; kept as "
                   "triangles", segment_of[t], check.inverted_faces, check.degenerate_faces);
      kept_list.push_back({{"segment", segment_of[t]},
                           {"inverted_faces", check.inverted_faces},
                           {"degenerate_faces", check.degenerate_faces}});
      s.pieces.push_back(triangles_piece(seg, segment_of[t]));
      ++kept;
      continue;
    }
    assembly::Piece piece;
    piece.segment = segment_of[t];
    piece.kind = 0;
    if (meshed[t].mesh.n_vertices() < in.left_loop.size() + in.right_loop.size())
      throw InternalError("tubes", "the mesh of tube segment " + std::to_string(segment_of[t]) +
                                       " lacks its interface samples");
    piece.shared.assign(meshed[t].mesh.n_vertices(), -1);
    for (size_t i = 0; i < in.left_loop.size(); ++i)
      piece.shared[i] = maps[t][size_t(in.left_loop[i])];
    for (size_t j = 0; j < in.right_loop.size(); ++j)
      piece.shared[in.left_loop.size() + j] = maps[t][size_t(in.right_loop[j])];
    const auto& st = meshed[t].stats;
    quads += st.quads;
    triangles += st.triangles;
    rings += st.rings;
    transitions += st.transitions;
    before += st.angle_deviation_before;
    after += st.angle_deviation_after;
    piece.mesh = std::move(meshed[t].mesh);
    s.pieces.push_back(std::move(piece));
  }
  artifact.kind = Artifact::Kind::kMesh;
  artifact.mesh = pieces_soup(s.pieces, true);
  const double n = meshed.empty() ? 1.0 : double(meshed.size());
  return {{"tubes", meshed.size()},
          {"kept_as_triangles", kept},
          {"kept_as_triangles_segments", kept_list},
          {"quads", quads},
          {"triangles", triangles},
          {"rings", rings},
          {"transitions", transitions},
          {"target_edge_length", o.target_edge_length},
          {"anisotropy", o.anisotropy},
          {"angle_deviation_before", before / n},
          {"angle_deviation_after", after / n}};
}

// Stage 9: one mesh, checked, with its quality report against the conditioned surface.
nlohmann::json run_assembly(State& s, const StageContext& ctx, Artifact& artifact) {
  std::vector<Eigen::Vector3d> points;
  points.reserve(s.segmentation.mesh.n_vertices());
  for (auto v : s.segmentation.mesh.vertices()) {
    const auto& p = s.segmentation.mesh.point(v);
    points.emplace_back(p[0], p[1], p[2]);
  }
  std::sort(s.pieces.begin(), s.pieces.end(),
            [](const auto& a, const auto& b) { return a.segment < b.segment; });
  auto r = assembly::run(points, s.pieces, *s.conditioned_soup, {}, ctx);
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
