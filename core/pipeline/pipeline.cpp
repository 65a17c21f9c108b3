#include "angiomesh/pipeline/pipeline.h"

#include "angiomesh/conditioning/conditioning.h"
#include "angiomesh/isosurface/isosurface.h"
#include "angiomesh/levelset/levelset.h"
#include "angiomesh/mesh/io.h"
#include "angiomesh/mesh/report.h"
#include "angiomesh/segmentation/segmentation.h"
#include "angiomesh/skeleton/skeleton.h"
#include "angiomesh/util/error.h"
#include "angiomesh/volume/io.h"

#include <spdlog/spdlog.h>
#include <sys/resource.h>
#include <time.h>
#include <algorithm>
#include <chrono>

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
  skeleton::Skeleton skeleton;
  segmentation::Result segmentation;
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
  s.conditioned = std::move(r.mesh);
  s.mesh = std::make_shared<PolygonSoup>(mesh::to_soup(s.conditioned));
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

const std::vector<Stage>& stages() {
  static const std::vector<Stage> table = {
      {"volume", run_volume},
      {"levelset", run_levelset},
      {"isosurface", run_isosurface},
      {"conditioning", run_conditioning},
      {"skeleton", run_skeleton},
      {"segmentation", run_segmentation},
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
  if (result.mesh) result.report["result"] = mesh::to_json(mesh::report(*result.mesh));
  return result;
}

}  // namespace angiomesh::pipeline
