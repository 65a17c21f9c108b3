// Stage 9: merging the pieces (core/assembly/assembly.h).
#include "angiomesh/assembly/assembly.h"

#include "angiomesh/util/error.h"

#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include <chrono>
#include <string>

namespace angiomesh::assembly {
namespace {
constexpr const char* kStage = "assembly";
}  // namespace

Result run(const std::vector<Eigen::Vector3d>& points, const std::vector<Piece>& pieces,
           const PolygonSoup& reference, const Options& options, const StageContext& context) {
  const auto start = std::chrono::steady_clock::now();
  Result result;
  PolygonSoup& out = result.mesh;
  auto& segment = out.face_ints["segment"];
  auto& kind = out.face_ints["kind"];
  std::vector<int32_t> output_of(points.size(), -1);  // segmented-mesh vertex -> output vertex
  for (size_t p = 0; p < pieces.size(); ++p) {
    context.cancel.throw_if_cancelled(kStage);
    const Piece& piece = pieces[p];
    const PolyMesh& m = piece.mesh;
    if (piece.shared.size() != m.n_vertices())
      throw InternalError(kStage, "piece of segment " + std::to_string(piece.segment) +
                                      " maps " + std::to_string(piece.shared.size()) + " of " +
                                      std::to_string(m.n_vertices()) + " vertices");
    std::vector<int32_t> local(m.n_vertices());
    for (auto v : m.vertices()) {
      const int32_t s = piece.shared[size_t(v.idx())];
      const auto& q = m.point(v);
      const Eigen::Vector3d position(q[0], q[1], q[2]);
      if (s < 0) {
        local[size_t(v.idx())] = int32_t(out.points.size());
        out.points.push_back(position);
        continue;
      }
      if (size_t(s) >= points.size())
        throw InternalError(kStage, "piece of segment " + std::to_string(piece.segment) +
                                        " maps a vertex outside the segmented mesh");
      if ((points[size_t(s)] - position).norm() > 1e-9)
        throw InternalError(kStage, "piece of segment " + std::to_string(piece.segment) +
                                        " moved the shared vertex " + std::to_string(s));
      if (output_of[size_t(s)] < 0) {
        output_of[size_t(s)] = int32_t(out.points.size());
        out.points.push_back(points[size_t(s)]);
        ++result.stats.shared_vertices;
      }
      local[size_t(v.idx())] = output_of[size_t(s)];
    }
    for (auto f : m.faces()) {
      std::vector<int32_t> face;
      for (auto v : m.fv_range(f)) face.push_back(local[size_t(v.idx())]);
      if (face.size() == 4) ++result.stats.quads;
      if (face.size() == 3) ++result.stats.triangles;
      out.faces.push_back(std::move(face));
      segment.push_back(piece.segment);
      kind.push_back(piece.kind);
    }
    context.progress(0.5 * double(p + 1) / double(pieces.size()), "merging");
  }
  result.stats.pieces = int64_t(pieces.size());
  result.stats.vertices = int64_t(out.points.size());
  result.stats.faces = int64_t(out.faces.size());

  context.progress(0.5, "checking");
  mesh::ReportOptions ro;
  ro.self_intersections = options.self_intersections;
  result.report = mesh::report(out, reference.faces.empty() ? nullptr : &reference, ro);
  const auto& r = result.report;
  std::string defect;
  if (r.non_manifold_edges || r.non_manifold_vertices)
    defect = std::to_string(r.non_manifold_edges) + " non-manifold edges, " +
             std::to_string(r.non_manifold_vertices) + " non-manifold vertices";
  else if (!r.closed) defect = std::to_string(r.boundary_edges) + " boundary edges";
  else if (!r.oriented) defect = std::to_string(r.inconsistently_oriented_edges) + " edges oriented inconsistently";
  else if (r.components != 1) defect = std::to_string(r.components) + " components";
  else if (r.genus != 0) defect = "genus " + std::to_string(r.genus.value_or(-1));
  if (!defect.empty()) throw InternalError(kStage, "the assembled mesh has " + defect);
  result.stats.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  spdlog::info("assembly: {} pieces, {} vertices, {} faces ({} quads, {} triangles); {:.3f} s",
               result.stats.pieces, result.stats.vertices, result.stats.faces, result.stats.quads,
               result.stats.triangles, result.stats.seconds);
  context.progress(1, "assembled");
  return result;
}

nlohmann::json to_json(const Stats& s) {
  return {{"pieces", s.pieces},
          {"vertices", s.vertices},
          {"faces", s.faces},
          {"quads", s.quads},
          {"triangles", s.triangles},
          {"quad_ratio", s.faces ? double(s.quads) / double(s.faces) : 0.0},
          {"shared_vertices", s.shared_vertices}};
}

}  // namespace angiomesh::assembly
