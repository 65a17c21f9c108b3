// angiomesh-bench: runs the pipeline on a benchmark case and writes a JSON report per stage
// (seconds, peak RSS, counts, quality), with ITK's topology-checked fast marching side by side.
// Run one case per process so peak RSS belongs to that case (bench/run does that).
#include "cases.h"
#include "itk_fast_marching.h"

#include "angiomesh/junctions/junction_mesher.h"
#include "angiomesh/levelset/levelset.h"
#include "angiomesh/mesh/io.h"
#include "angiomesh/mesh/report.h"
#include "angiomesh/pipeline/pipeline.h"
#include "angiomesh/util/allocator.h"
#include "angiomesh/util/error.h"
#include "angiomesh/volume/io.h"

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>
#include <algorithm>
#include <chrono>
#include <fstream>
#include <iostream>
#include <limits>

namespace {

using namespace angiomesh;

// The level set against ITK's topology-checked fast marching over the same region: the same
// volume, seeds and cost, both stopping once the arrival time passes the level t the pipeline
// chose (ours with level = t given, so it does not march on to find t); then ITK once more,
// stopped at the number of voxels ours conquered, since the two metrics (ours: 14-neighbour
// steps with the directional cost; ITK: 6-neighbour eikonal, isotropic cost) cover slightly
// different regions by the same time. Each timing is the best of `repeat` runs. Ours is timed by
// levelset::Result::seconds (march and result arrays); ITK by its Update().
nlohmann::json compare_with_itk(const Volume& normalized,
                                const pipeline::StageReport& levelset_stage,
                                const pipeline::Params& params, int repeat, bool whole_volume) {
  const auto& ls = levelset_stage.stats;
  std::vector<std::array<int, 3>> seeds;
  std::vector<Eigen::Vector3i> our_seeds;
  for (const auto& s : ls["seeds"]) {
    seeds.push_back({s[0].get<int>(), s[1].get<int>(), s[2].get<int>()});
    our_seeds.emplace_back(seeds.back()[0], seeds.back()[1], seeds.back()[2]);
  }
  // Over the whole volume both marches run until no voxel is left to conquer (the region the
  // issue's ITK figure was measured over); otherwise both stop at the pipeline's t.
  const double level =
      whole_volume ? double(std::numeric_limits<float>::max()) : ls["level"].get<double>();
  levelset::Options options;
  options.level = level;
  options.cost_min = params.cost_min;
  options.close_notches = params.close_notches;  // as the pipeline runs the stage
  double ours_seconds = 1e300;
  int64_t ours_conquered = 0, ours_pops = 0;
  for (int n = 0; n < repeat; ++n) {
    const auto r = levelset::run(normalized, our_seeds, options);
    ours_seconds = std::min(ours_seconds, r.seconds);
    ours_conquered = r.conquered;
    ours_pops = r.popped;
  }
  const auto& sp = normalized.spacing;
  auto itk_best = [&](int64_t target_alive) {
    bench::ItkFastMarchingResult best;
    best.seconds = 1e300;
    for (int n = 0; n < repeat; ++n) {
      const auto r =
          bench::itk_fast_marching(normalized.dims, {sp.x(), sp.y(), sp.z()}, normalized.data,
                                   seeds, level, params.cost_min, target_alive);
      if (r.seconds < best.seconds) best = r;
    }
    return best;
  };
  const auto same_time = itk_best(0);
  // Over the whole volume both conquer everything they can reach: the count is the same region.
  const auto same_count = whole_volume ? same_time : itk_best(ours_conquered);
  auto rate = [](int64_t voxels, double seconds) {
    return seconds > 0 ? double(voxels) / seconds : 0.0;
  };
  const double ours_rate = rate(ours_conquered, ours_seconds);
  auto itk_json = [&](const bench::ItkFastMarchingResult& r) {
    return nlohmann::json{{"seconds", r.seconds},
                          {"cpu_seconds", r.cpu_seconds},
                          {"alive_voxels", r.alive},
                          {"reached_voxels", r.reached},
                          {"voxels_per_second", rate(r.alive, r.seconds)},
                          {"speedup", ours_seconds > 0 ? r.seconds / ours_seconds : 0.0},
                          {"rate_ratio", ours_rate / std::max(rate(r.alive, r.seconds), 1e-300)}};
  };
  const double stage_seconds = levelset_stage.seconds;
  return {{"level", level},
          {"whole_volume", whole_volume},
          {"repeat", repeat},
          {"ours_seconds", ours_seconds},
          {"ours_conquered_voxels", ours_conquered},
          {"ours_heap_pops", ours_pops},
          {"ours_voxels_per_second", ours_rate},
          {"ours_stage_seconds", stage_seconds},
          {"same_level", itk_json(same_time)},
          {"same_count", itk_json(same_count)},
          // The figures bench/run prints and earlier reports used.
          {"seconds", same_time.seconds},
          {"reached_voxels", same_time.alive},
          {"voxels_per_second", rate(same_time.alive, same_time.seconds)},
          {"speedup_levelset", ours_seconds > 0 ? same_time.seconds / ours_seconds : 0.0},
          {"speedup_stage", stage_seconds > 0 ? same_time.seconds / stage_seconds : 0.0}};
}

// The paper's central claim, measured: MIQ on (almost) the whole surface against MIQ per junction.
// mesh_junction needs a boundary, so the whole segmented surface is taken except its first
// endpoint cap (a disk: the tree with one cap cut off), at the pipeline's target edge length.
// The divided approach's figures are the junctions stage's (all patches) and the tubes stage's.
nlohmann::json global_miq(const PolygonSoup& segmented, double h) {
  const auto& kind = segmented.face_ints.at("kind");
  const auto& segment = segmented.face_ints.at("segment");
  int32_t cap = -1;
  for (size_t f = 0; f < segmented.faces.size(); ++f)
    if (kind[f] == 2 && (cap < 0 || segment[f] < cap)) cap = segment[f];
  if (cap < 0) return {{"skipped", "the surface has no endpoint cap to open it at"}};
  PolygonSoup patch;
  std::vector<int32_t> id(segmented.points.size(), -1);
  for (size_t f = 0; f < segmented.faces.size(); ++f) {
    if (segment[f] == cap) continue;
    auto& face = patch.faces.emplace_back();
    for (int32_t v : segmented.faces[f]) {
      if (id[size_t(v)] < 0) {
        id[size_t(v)] = int32_t(patch.points.size());
        patch.points.push_back(segmented.points[size_t(v)]);
      }
      face.push_back(id[size_t(v)]);
    }
  }
  const TriMesh mesh = mesh::to_trimesh(patch);
  junctions::JunctionOptions o;
  o.target_edge_length = h;
  const auto start = std::chrono::steady_clock::now();
  const auto r = junctions::mesh_junction(mesh, junctions::boundary_loops(mesh), o);
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  nlohmann::json j = junctions::to_json(r.stats);
  j["patch_faces"] = mesh.n_faces();
  j["opened_at_endpoint_segment"] = cap;
  j["wall_seconds"] = wall;
  j["failure"] = r.failure;
  return j;
}

nlohmann::json run_case(const std::string& name, const std::filesystem::path& data, bool with_itk,
                        const std::string& until, const pipeline::Params& params, int repeat,
                        bool with_global_miq, bool itk_whole_volume) {
  const pipeline::Input input = bench::case_input(name, data);
  if (!input.volume && !std::filesystem::exists(input.path))
    return {{"case", name}, {"skipped", "not found: " + input.path.string()}};
  // Only the artifacts the report needs after the run are kept, and the volume not at all (it
  // is normalised again for the ITK comparison): an artifact held here stays mapped while the
  // later stages run, so they fault in fresh pages for what they allocate instead of reusing
  // its — on AVM the normalised volume made conditioning and the skeleton 1.5–4 s slower each
  // than in `angiomesh run` (conditioning 7.1–7.8 s against 5.3–5.7 s, skeleton 7.5–9.3 s
  // against 5.0–5.2 s).
  const bool tubes_wanted = until.empty() || until == "tubes" || until == "assembly";
  std::shared_ptr<const PolygonSoup> isosurface, conditioned, segmented, tubes;
  pipeline::Callbacks callbacks;
  callbacks.artifact = [&](const pipeline::Artifact& a) {
    if (tubes_wanted && a.stage == "isosurface") isosurface = a.mesh;
    if (tubes_wanted && a.stage == "conditioning") conditioned = a.mesh;
    if (with_global_miq && a.stage == "segmentation") segmented = a.mesh;
    if (a.stage == "tubes") tubes = a.mesh;
  };
  pipeline::RunOptions options;
  options.until = until;
  const auto result = pipeline::run(input, params, options, callbacks);
  nlohmann::json report = result.report;
  report["case"] = name;
  double ours_seconds = 0, ours_cpu = 0;
  for (const auto& s : result.stages)
    if (s.name == "levelset" || s.name == "isosurface") {
      ours_seconds += s.seconds;
      ours_cpu += s.cpu_seconds;
    }
  // The tubes on their own (the anisotropy comparison of issue 6): faces and their distance to the
  // conditioned surface they replace.
  if (tubes && conditioned && !tubes->faces.empty()) {
    const auto d = mesh::distance(*tubes, *conditioned);
    int64_t quads = 0;
    for (const auto& f : tubes->faces) quads += f.size() == 4;
    report["tubes_quality"] = {{"faces", tubes->faces.size()},
                               {"quads", quads},
                               {"quad_ratio", double(quads) / double(tubes->faces.size())},
                               {"hausdorff_to_conditioned", d.hausdorff_to_ref},
                               {"mean_to_conditioned", d.mean_to_ref}};
    // Against the isosurface too, which does not depend on target_edge_length: runs at different
    // edge lengths (an isotropic run coarse enough to match the anisotropic one's error) compare
    // on one reference.
    if (isosurface && !isosurface->faces.empty()) {
      const auto di = mesh::distance(*tubes, *isosurface);
      report["tubes_quality"]["hausdorff_to_isosurface"] = di.hausdorff_to_ref;
      report["tubes_quality"]["mean_to_isosurface"] = di.mean_to_ref;
    }
  }
  report["levelset_isosurface_seconds"] = ours_seconds;
  report["levelset_isosurface_cpu_seconds"] = ours_cpu;
  if (with_global_miq && segmented) {
    double h = 0;
    for (const auto& st : result.stages)
      if (st.name == "conditioning") h = st.stats["target_edge_length"].get<double>();
    report["global_miq"] = global_miq(*segmented, h);
  }
  if (with_itk && result.stages.size() > 1)
    report["itk_fast_marching"] =
        compare_with_itk(*bench::normalized_volume(input, params), result.stages.at(1), params,
                         repeat, itk_whole_volume);
  return report;
}

}  // namespace

int main(int argc, char** argv) {
  angiomesh::tune_allocator();  // first, before any thread starts
  CLI::App app{"angiomesh-bench: stage timings, memory and quality on one benchmark case"};
  std::string name = "phantom:paper-scale", out, until;
  std::string data = "../shared/data";
  bool no_itk = false, global = false, whole_volume = false;
  int repeat = 3;
  app.add_option("--case", name, "phantom:NAME or a path relative to --data");
  app.add_option("--data", data, "The shared data folder");
  app.add_option("--out", out, "Write the JSON report here (default: stdout)");
  app.add_option("--until", until, "Last stage to run");
  app.add_flag("--no-itk", no_itk, "Skip the ITK fast-marching baseline");
  app.add_flag("--global-miq", global,
               "Also run MIQ on the whole segmented surface (opened at one endpoint cap)");
  app.add_flag("--itk-whole-volume", whole_volume,
               "Compare with ITK over the whole volume (both march until nothing is left) instead "
               "of stopping at the pipeline's level t");
  app.add_option("--repeat", repeat, "Runs per level-set timing against ITK (best is kept)")
      ->check(CLI::Range(1, 100));
  std::vector<std::string> sets;
  app.add_option("--set", sets, "Pipeline parameter key=value (repeatable)");
  CLI11_PARSE(app, argc, argv);
  spdlog::set_level(spdlog::level::warn);
  try {
    pipeline::Params params;
    for (const auto& kv : sets) {
      const auto eq = kv.find('=');
      if (eq == std::string::npos) throw InvalidInput("bench", "--set expects key=value, got " + kv);
      pipeline::apply(params, kv.substr(0, eq), kv.substr(eq + 1));
    }
    auto report = run_case(name, data, !no_itk, until, params, repeat, global, whole_volume);
    report["set"] = sets;
    if (out.empty()) std::cout << report.dump(2) << "\n";
    else std::ofstream(out) << report.dump(2) << "\n";
  } catch (const angiomesh::Error& e) {
    std::cerr << "angiomesh-bench: " << e.what() << "\n";
    return 2;
  }
  return 0;
}
