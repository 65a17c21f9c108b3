// `angiomesh check MESH [--ref REF] [--json] [--no-self-intersections] [--list-self-intersections N]`:
// the mesh report (topology, validity, quality, distances to a reference) of any mesh file, for
// people and (--json) scripts; where the crossings are, on request.
#include "commands.h"

#include "angiomesh/mesh/io.h"
#include "angiomesh/mesh/report.h"

#include <nlohmann/json.hpp>

#include <chrono>
#include <iostream>
#include <memory>
#include <optional>

namespace angiomesh::cli {
namespace {

struct CheckArgs {
  std::string path;
  std::string reference;
  bool json = false;
  bool no_self_intersections = false;
  int list_self_intersections = 0;
};

// Up to `limit` intersecting face pairs: indices, centroids (mm) and the faces' integer
// properties (an assembled mesh's `segment` and `kind`), as text lines or JSON.
nlohmann::json intersecting_pairs(const PolygonSoup& soup, int limit) {
  nlohmann::json out = nlohmann::json::array();
  const auto pairs = mesh::self_intersecting_pairs(soup);
  auto face = [&](int32_t f) {
    Eigen::Vector3d c = Eigen::Vector3d::Zero();
    for (int32_t v : soup.faces[size_t(f)]) c += soup.points[size_t(v)];
    c /= double(soup.faces[size_t(f)].size());
    nlohmann::json j = {{"face", f}, {"centroid", {c.x(), c.y(), c.z()}}};
    for (const auto& [name, values] : soup.face_ints)
      if (size_t(f) < values.size()) j[name] = values[size_t(f)];
    return j;
  };
  for (size_t i = 0; i < pairs.size() && int(i) < limit; ++i)
    out.push_back({face(pairs[i].first), face(pairs[i].second)});
  return out;
}

void check(const CheckArgs& args) {
  const auto start = std::chrono::steady_clock::now();
  const PolygonSoup soup = mesh::read(args.path);
  std::optional<PolygonSoup> reference;
  if (!args.reference.empty()) reference = mesh::read(args.reference);
  mesh::ReportOptions options;
  options.self_intersections = !args.no_self_intersections;
  const mesh::Report r = mesh::report(soup, reference ? &*reference : nullptr, options);
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  if (args.json) {
    nlohmann::json out = mesh::to_json(r);
    out["path"] = args.path;
    if (reference) out["reference"] = args.reference;
    out["seconds"] = seconds;
    if (args.list_self_intersections > 0)
      out["intersecting_pairs"] = intersecting_pairs(soup, args.list_self_intersections);
    std::cout << out.dump(2) << "\n";
    return;
  }
  std::cout << "mesh: " << args.path << "\n";
  if (reference) std::cout << "reference: " << args.reference << "\n";
  std::cout << mesh::to_text(r);
  if (args.list_self_intersections > 0)
    for (const auto& pair : intersecting_pairs(soup, args.list_self_intersections)) {
      std::cout << "intersecting pair:";
      for (const auto& f : pair) {
        std::cout << " face " << f["face"].get<int>() << " at (" << f["centroid"][0].get<double>()
                  << ", " << f["centroid"][1].get<double>() << ", "
                  << f["centroid"][2].get<double>() << ")";
        for (const auto& [key, value] : f.items())
          if (key != "face" && key != "centroid") std::cout << " " << key << " " << value;
        std::cout << ";";
      }
      std::cout << "\n";
    }
}

}  // namespace

void add_mesh_commands(CLI::App& app) {
  auto args = std::make_shared<CheckArgs>();
  CLI::App* cmd = app.add_subcommand(
      "check",
      "Print a mesh's report: counts, faces by size, quad ratio, valence, boundary loops, "
      "components, Euler characteristic, genus, manifoldness, orientation, degenerate faces, "
      "self-intersections, quad angle deviation, aspect ratio, scaled Jacobian and, with --ref, "
      "Hausdorff and mean distances. Exit code 0 whenever the file could be read, even if the "
      "mesh is invalid (open, non-manifold, self-intersecting: the report says so); 2 when a file "
      "is missing or malformed");
  cmd->add_option("mesh", args->path, "Mesh file (.obj, .ply, .off, .vtk, .vtp, .stl)")->required();
  cmd->add_option("--ref", args->reference,
                  "Reference surface: adds one- and two-sided Hausdorff and mean distances (mm)");
  cmd->add_flag("--json", args->json,
                "Print one JSON object (the report's fields, distances in mm)");
  cmd->add_flag("--no-self-intersections", args->no_self_intersections,
                "Skip the self-intersection test (the slowest part on large meshes)");
  cmd->add_option("--list-self-intersections", args->list_self_intersections,
                  "Also list up to N intersecting face pairs: face indices, centroids (mm) and "
                  "the faces' integer properties (an assembled mesh's segment and kind)")
      ->check(CLI::NonNegativeNumber);
  cmd->callback([args] { check(*args); });
}

}  // namespace angiomesh::cli
