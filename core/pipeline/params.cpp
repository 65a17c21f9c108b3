#include "angiomesh/pipeline/params.h"

#include "angiomesh/util/error.h"

#include <nlohmann/json.hpp>
#include <charconv>
#include <cmath>
#include <functional>
#include <map>
#include <sstream>

namespace angiomesh::pipeline {
namespace {

constexpr const char* kStage = "params";

double parse_double(const std::string& key, const std::string& text, double lo, double hi) {
  double v = 0;
  const char* end = text.data() + text.size();
  auto [ptr, ec] = std::from_chars(text.data(), end, v);
  if (ec != std::errc() || ptr != end || !std::isfinite(v))
    throw InvalidInput(kStage, key + ": '" + text + "' is not a number");
  if (v < lo || v > hi) {
    std::ostringstream os;
    os << key << ": " << text << " is out of range [" << lo << ", " << hi << "]";
    throw InvalidInput(kStage, os.str());
  }
  return v;
}

int64_t parse_int(const std::string& key, const std::string& text, int64_t lo, int64_t hi) {
  int64_t v = 0;
  const char* end = text.data() + text.size();
  auto [ptr, ec] = std::from_chars(text.data(), end, v);
  if (ec != std::errc() || ptr != end)
    throw InvalidInput(kStage, key + ": '" + text + "' is not an integer");
  if (v < lo || v > hi)
    throw InvalidInput(kStage, key + ": " + text + " is out of range [" + std::to_string(lo) +
                                   ", " + std::to_string(hi) + "]");
  return v;
}

bool parse_bool(const std::string& key, const std::string& text) {
  if (text == "on" || text == "true" || text == "1") return true;
  if (text == "off" || text == "false" || text == "0") return false;
  throw InvalidInput(kStage, key + ": '" + text + "' is not one of on|off|true|false|1|0");
}

struct Spec {
  std::string default_and_range;
  std::function<void(Params&, const std::string&, const std::string&)> set;
};

const std::map<std::string, Spec>& specs() {
  static const std::map<std::string, Spec> table = {
      {"level",
       {"auto | arrival time > 0 (auto: from the growth curve, levelset/levelset.h)",
        [](Params& p, const std::string& k, const std::string& v) {
          if (v == "auto")
            p.level.reset();
          else
            p.level = parse_double(k, v, 1e-9, 1e9);
        }}},
      {"cost_min",
       {"1e-3, (0, 1]: lower clamp of the fast-marching cost",
        [](Params& p, const std::string& k, const std::string& v) {
          p.cost_min = parse_double(k, v, 1e-9, 1.0);
        }}},
      {"close_notches",
       {"on, on|off: close the slits topology control leaves where the front met itself inside "
        "bright vessel (levelset/levelset.h)",
        [](Params& p, const std::string& k, const std::string& v) {
          p.close_notches = parse_bool(k, v);
        }}},
      {"target_edge_length",
       {"auto | mm in [0.01, 100] (auto: the mean voxel spacing; a surface file: its mean edge "
        "length)",
        [](Params& p, const std::string& k, const std::string& v) {
          if (v == "auto")
            p.target_edge_length.reset();
          else
            p.target_edge_length = parse_double(k, v, 0.01, 100);
        }}},
      {"smoothing_iterations",
       {"3, [0, 100]",
        [](Params& p, const std::string& k, const std::string& v) {
          p.smoothing_iterations = static_cast<int>(parse_int(k, v, 0, 100));
        }}},
      {"prune_factor",
       {"1, [0, 20]: skeleton branches shorter than factor x radius are pruned",
        [](Params& p, const std::string& k, const std::string& v) {
          p.prune_factor = parse_double(k, v, 0, 20);
        }}},
      {"junction_radius_factor",
       {"1.5, [0.5, 5]: Algorithm 1 growth radius factor",
        [](Params& p, const std::string& k, const std::string& v) {
          p.junction_radius_factor = parse_double(k, v, 0.5, 5);
        }}},
      {"short_tube_factor",
       {"1, [0, 10]: a tube shorter than factor x target_edge_length between its planned cuts is "
        "not cut out; its two junctions and it become one junction (0: keep every tube)",
        [](Params& p, const std::string& k, const std::string& v) {
          p.short_tube_factor = parse_double(k, v, 0, 10);
        }}},
      {"junction_mesher",
       {"miq | triangles: junctions by Mixed-Integer Quadrangulation, or their conditioned "
        "triangles",
        [](Params& p, const std::string& k, const std::string& v) {
          if (v == "miq")
            p.junction_mesher = JunctionMesher::kMiq;
          else if (v == "triangles")
            p.junction_mesher = JunctionMesher::kTriangles;
          else
            throw InvalidInput(kStage, k + ": '" + v + "' is not one of miq|triangles");
        }}},
      {"junction_fallback",
       {"quads | triangles | fail: a junction MIQ cannot mesh (or one over junction_max_faces) is "
        "recombined into quads (paired and split triangles, keeping its triangles where that fails "
        "too), keeps its triangles, or fails the job; the stats name each such junction",
        [](Params& p, const std::string& k, const std::string& v) {
          if (v == "fail")
            p.junction_fallback = JunctionFallback::kFail;
          else if (v == "triangles")
            p.junction_fallback = JunctionFallback::kTriangles;
          else if (v == "quads")
            p.junction_fallback = JunctionFallback::kQuads;
          else
            throw InvalidInput(kStage, k + ": '" + v + "' is not one of quads|triangles|fail");
        }}},
      {"junction_max_faces",
       {"10000, [100, 10000000]: junction patches with more triangles are not meshed by MIQ (a "
        "junction failure, see junction_fallback)",
        [](Params& p, const std::string& k, const std::string& v) {
          p.junction_max_faces = parse_int(k, v, 100, 10000000);
        }}},
      {"recombine_max_faces",
       {"2000000, [0, 10000000]: under junction_fallback=quads, junction patches with more "
        "triangles keep them instead of being recombined into quads",
        [](Params& p, const std::string& k, const std::string& v) {
          p.recombine_max_faces = parse_int(k, v, 0, 10000000);
        }}},
      {"recombine_coarse_max_faces",
       {"50000, [0, 10000000]: junction patches with more triangles are recombined on their own "
        "triangles (quads of h/2) instead of a coarse remeshing at 2h (quads of h), which crosses "
        "the walls of a patch that large",
        [](Params& p, const std::string& k, const std::string& v) {
          p.recombine_coarse_max_faces = parse_int(k, v, 0, 10000000);
        }}},
      {"recombine_decimate",
       {"on | off: patches over recombine_coarse_max_faces are first recombined on their "
        "triangles coarsened by edge collapses, flips and a relaxation, each checked for "
        "crossings (AVM's nidus: 143k quads instead of 393k); off: on their own triangles "
        "(quads of h/2)",
        [](Params& p, const std::string& k, const std::string& v) {
          p.recombine_decimate = parse_bool(k, v);
        }}},
      {"recombine_decimate_scale",
       {"2, [1, 4]: the edge length, × h, that recombine_decimate coarsens those patches to; "
        "longer gives fewer, larger quads with corners further from 90° (AVM's nidus at 1.6 / 2: "
        "~165k / 125k quads; the whole mesh at 8.6° / 9.3°)",
        [](Params& p, const std::string& k, const std::string& v) {
          p.recombine_decimate_scale = parse_double(k, v, 1, 4);
        }}},
      {"recombine_coarse_scale",
       {"3, [1, 4]: the edge length, × h, of the coarse triangles the recombination remeshes a "
        "patch to before pairing them (the split halves it); shortened so that every interface "
        "has at least 6 coarse edges",
        [](Params& p, const std::string& k, const std::string& v) {
          p.recombine_coarse_scale = parse_double(k, v, 1, 4);
        }}},
      {"recombine_pair_deviation",
       {"45, [0, 90] degrees: the recombination pairs two coarse triangles into a quad only if "
        "every corner of the quad is within this of 90° (the rest are split as triangles, with a "
        "valence-3 centre)",
        [](Params& p, const std::string& k, const std::string& v) {
          p.recombine_pair_deviation = parse_double(k, v, 0, 90);
        }}},
      {"follow_distance",
       {"0.5, [0, 10] × target_edge_length: where a vertex of the conditioned surface lies further "
        "than this from the assembled mesh (a tip, a fin or a groove narrower than the quads), "
        "the mesh vertex nearest to it moves onto it if that brings the mesh nearer there without "
        "a poor corner or a crossing; 0: off",
        [](Params& p, const std::string& k, const std::string& v) {
          p.follow_distance = parse_double(k, v, 0, 10);
        }}},
      {"anisotropy",
       {"3, [1, 10]: tube anisotropy s",
        [](Params& p, const std::string& k, const std::string& v) {
          p.anisotropy = parse_double(k, v, 1, 10);
        }}},
      {"tube_max_deviation",
       {"1, [0, 100] × target_edge_length: a tube mesh farther than this from the tube's "
        "triangles (rings s·h apart cut across a bend or bulge), or than the farthest junction "
        "mesh from its own if that is closer (not below 0.25), is meshed again at anisotropy "
        "s/2, then 1, keeping the first within it (else the closest); 0: never",
        [](Params& p, const std::string& k, const std::string& v) {
          p.tube_max_deviation = parse_double(k, v, 0, 100);
        }}},
      {"rotation_optimisation",
       {"on | off", [](Params& p, const std::string& k,
                       const std::string& v) { p.rotation_optimisation = parse_bool(k, v); }}},
      {"threads",
       {"0 (all), [0, 256]",
        [](Params& p, const std::string& k, const std::string& v) {
          p.threads = static_cast<int>(parse_int(k, v, 0, 256));
        }}},
      {"window_low",
       {"explicit intensity window low (raw units); with window_high",
        [](Params& p, const std::string& k, const std::string& v) {
          p.window_low = parse_double(k, v, -1e12, 1e12);
        }}},
      {"window_high",
       {"explicit intensity window high (raw units); > window_low",
        [](Params& p, const std::string& k, const std::string& v) {
          p.window_high = parse_double(k, v, -1e12, 1e12);
        }}},
      {"percentile_low",
       {"0.5, [0, 50]",
        [](Params& p, const std::string& k, const std::string& v) {
          p.percentile_low = parse_double(k, v, 0, 50);
        }}},
      {"percentile_high",
       {"99.5, [50, 100]",
        [](Params& p, const std::string& k, const std::string& v) {
          p.percentile_high = parse_double(k, v, 50, 100);
        }}},
      {"max_voxels",
       {"2^30, [1, 2^34]",
        [](Params& p, const std::string& k, const std::string& v) {
          p.max_voxels = parse_int(k, v, 1, int64_t{1} << 34);
        }}},
      {"seeds",
       {"';'-separated i,j,k voxel seeds (or use --seed / --seed-mm)",
        [](Params& p, const std::string&, const std::string& v) {
          p.seeds.clear();
          std::stringstream ss(v);
          std::string item;
          while (std::getline(ss, item, ';'))
            if (!item.empty()) p.seeds.push_back(parse_seed(item, Seed::Kind::kVoxel));
        }}},
  };
  return table;
}

}  // namespace

void apply(Params& params, const std::string& key, const std::string& value) {
  const auto& table = specs();
  const auto it = table.find(key);
  if (it == table.end()) {
    std::string keys;
    for (const auto& [k, spec] : table) keys += (keys.empty() ? "" : ", ") + k;
    throw InvalidInput(kStage, "unknown parameter '" + key + "' (valid: " + keys + ")");
  }
  it->second.set(params, key, value);
}

void validate(const Params& params) {
  if (params.window_low.has_value() != params.window_high.has_value())
    throw InvalidInput(kStage, "window_low and window_high must be given together");
  if (params.window_low && *params.window_high <= *params.window_low)
    throw InvalidInput(kStage, "window_high must be greater than window_low");
  if (params.percentile_high <= params.percentile_low)
    throw InvalidInput(kStage, "percentile_high must be greater than percentile_low");
}

void apply_json(Params& params, const nlohmann::json& object) {
  if (!object.is_object()) throw InvalidInput(kStage, "parameters must be a JSON object");
  for (const auto& [key, value] : object.items()) {
    if (key == "seeds") {
      if (!value.is_array()) throw InvalidInput(kStage, "seeds: must be an array");
      params.seeds.clear();
      for (const auto& s : value) {
        const bool voxel = s.contains("voxel");
        const auto& a = voxel ? s["voxel"] : s.value("mm", nlohmann::json());
        if (!a.is_array() || a.size() != 3 || !a[0].is_number() || !a[1].is_number() ||
            !a[2].is_number())
          throw InvalidInput(kStage, "seeds: each seed is {\"voxel\":[i,j,k]} or {\"mm\":[x,y,z]}");
        params.seeds.push_back({voxel ? Seed::Kind::kVoxel : Seed::Kind::kPhysical,
                                {a[0].get<double>(), a[1].get<double>(), a[2].get<double>()}});
      }
      continue;
    }
    std::string text;
    if (value.is_string()) text = value.get<std::string>();
    else if (value.is_boolean()) text = value.get<bool>() ? "on" : "off";
    else if (value.is_number_integer()) text = std::to_string(value.get<int64_t>());
    else if (value.is_number()) text = nlohmann::json(value.get<double>()).dump();
    else throw InvalidInput(kStage, key + ": must be a number, string or boolean");
    apply(params, key, text);
  }
}

Seed parse_seed(const std::string& text, Seed::Kind kind) {
  Seed seed{kind, {}};
  std::stringstream ss(text);
  std::string part;
  int n = 0;
  while (std::getline(ss, part, ',')) {
    if (n == 3) break;
    const auto start = part.find_first_not_of(' ');
    part = start == std::string::npos ? "" : part.substr(start);
    seed.value[n++] = parse_double("seed", part, -1e9, 1e9);
  }
  if (n != 3 || std::getline(ss, part, ','))
    throw InvalidInput(kStage, "seed '" + text + "' must be three comma-separated numbers");
  if (kind == Seed::Kind::kVoxel)
    for (int a = 0; a < 3; ++a)
      if (seed.value[a] != std::floor(seed.value[a]))
        throw InvalidInput(kStage, "voxel seed '" + text + "' must be integer indices");
  return seed;
}

nlohmann::json to_json(const Params& p) {
  nlohmann::json seeds = nlohmann::json::array();
  for (const auto& s : p.seeds)
    seeds.push_back({{s.kind == Seed::Kind::kVoxel ? "voxel" : "mm",
                      {s.value.x(), s.value.y(), s.value.z()}}});
  nlohmann::json j = {
      {"seeds", seeds},
      {"level", p.level ? nlohmann::json(*p.level) : nlohmann::json("auto")},
      {"cost_min", p.cost_min},
      {"close_notches", p.close_notches},
      {"target_edge_length",
       p.target_edge_length ? nlohmann::json(*p.target_edge_length) : nlohmann::json("auto")},
      {"smoothing_iterations", p.smoothing_iterations},
      {"prune_factor", p.prune_factor},
      {"junction_radius_factor", p.junction_radius_factor},
      {"short_tube_factor", p.short_tube_factor},
      {"junction_mesher", p.junction_mesher == JunctionMesher::kMiq ? "miq" : "triangles"},
      {"junction_fallback", p.junction_fallback == JunctionFallback::kFail        ? "fail"
                            : p.junction_fallback == JunctionFallback::kTriangles ? "triangles"
                                                                                  : "quads"},
      {"junction_max_faces", p.junction_max_faces},
      {"recombine_max_faces", p.recombine_max_faces},
      {"recombine_coarse_max_faces", p.recombine_coarse_max_faces},
      {"recombine_decimate", p.recombine_decimate},
      {"recombine_decimate_scale", p.recombine_decimate_scale},
      {"recombine_coarse_scale", p.recombine_coarse_scale},
      {"recombine_pair_deviation", p.recombine_pair_deviation},
      {"follow_distance", p.follow_distance},
      {"anisotropy", p.anisotropy},
      {"tube_max_deviation", p.tube_max_deviation},
      {"rotation_optimisation", p.rotation_optimisation},
      {"threads", p.threads},
      {"percentile_low", p.percentile_low},
      {"percentile_high", p.percentile_high},
      {"max_voxels", p.max_voxels},
  };
  if (p.window_low && p.window_high) {
    j["window_low"] = *p.window_low;
    j["window_high"] = *p.window_high;
  }
  return j;
}

std::vector<std::pair<std::string, std::string>> describe_params() {
  std::vector<std::pair<std::string, std::string>> out;
  for (const auto& [k, spec] : specs()) out.emplace_back(k, spec.default_and_range);
  return out;
}

}  // namespace angiomesh::pipeline
