// Stage 4: smoothing and isotropic remeshing (core/conditioning/conditioning.h).
#include "angiomesh/conditioning/conditioning.h"

#include "angiomesh/mesh/io.h"
#include "angiomesh/mesh/report.h"
#include "angiomesh/util/error.h"

#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/Polygon_mesh_processing/orient_polygon_soup.h>
#include <CGAL/Polygon_mesh_processing/polygon_soup_to_polygon_mesh.h>
#include <CGAL/Polygon_mesh_processing/remesh.h>
#include <CGAL/Polygon_mesh_processing/self_intersections.h>
#include <CGAL/Polygon_mesh_processing/triangulate_hole.h>
#include <CGAL/Surface_mesh.h>
#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <iterator>
#include <string>
#include <vector>

namespace angiomesh::conditioning {
namespace {

namespace PMP = CGAL::Polygon_mesh_processing;
using K = CGAL::Exact_predicates_inexact_constructions_kernel;
using Point = K::Point_3;
using SurfaceMesh = CGAL::Surface_mesh<Point>;
using Clock = std::chrono::steady_clock;
constexpr const char* kStage = "conditioning";

double since(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
}

// Fan-triangulates polygons and drops unreferenced points.
PolygonSoup triangles_only(const PolygonSoup& in, int64_t* split = nullptr,
                           int64_t* dropped = nullptr) {
  PolygonSoup out;
  std::vector<int32_t> remap(in.points.size(), -1);
  auto index = [&](int32_t v) {
    if (remap[size_t(v)] < 0) {
      remap[size_t(v)] = int32_t(out.points.size());
      out.points.push_back(in.points[size_t(v)]);
    }
    return remap[size_t(v)];
  };
  out.faces.reserve(in.faces.size());
  for (const auto& f : in.faces) {
    if (f.size() > 3 && split) ++*split;
    for (size_t c = 1; c + 1 < f.size(); ++c) out.faces.push_back({index(f[0]), index(f[c]), index(f[c + 1])});
  }
  if (dropped) *dropped = int64_t(in.points.size() - out.points.size());
  return out;
}

SurfaceMesh to_surface_mesh(const PolygonSoup& soup) {
  std::vector<Point> points;
  points.reserve(soup.points.size());
  for (const auto& p : soup.points) points.emplace_back(p.x(), p.y(), p.z());
  std::vector<std::array<size_t, 3>> faces;
  faces.reserve(soup.faces.size());
  for (const auto& f : soup.faces) faces.push_back({size_t(f[0]), size_t(f[1]), size_t(f[2])});
  SurfaceMesh sm;
  if (!PMP::is_polygon_soup_a_polygon_mesh(faces))
    throw InvalidInput(kStage, "surface is not an oriented 2-manifold (its faces do not form a "
                               "polygon mesh)");
  PMP::polygon_soup_to_polygon_mesh(points, faces, sm);
  return sm;
}

PolygonSoup to_soup(const SurfaceMesh& sm) {
  PolygonSoup soup;
  std::vector<int32_t> index(sm.number_of_vertices() + sm.number_of_removed_vertices(), -1);
  for (auto v : sm.vertices()) {
    index[size_t(v)] = int32_t(soup.points.size());
    const Point& p = sm.point(v);
    soup.points.emplace_back(p.x(), p.y(), p.z());
  }
  soup.faces.reserve(sm.number_of_faces());
  for (auto f : sm.faces()) {
    std::vector<int32_t> face;
    for (auto v : CGAL::vertices_around_face(sm.halfedge(f), sm)) face.push_back(index[size_t(v)]);
    soup.faces.push_back(std::move(face));
  }
  return soup;
}

double mean_edge_length(const PolygonSoup& soup) {
  double sum = 0;
  int64_t count = 0;
  for (const auto& f : soup.faces)
    for (size_t c = 0; c < f.size(); ++c) {
      sum += (soup.points[size_t(f[c])] - soup.points[size_t(f[(c + 1) % f.size()])]).norm();
      ++count;
    }
  return count ? sum / double(count) : 0;  // interior edges are counted twice, evenly
}

// Taubin λ|μ smoothing [17] with uniform weights: x ← x + λ·Δx, then x ← x + μ·Δx per iteration.
void smooth_taubin(PolygonSoup& soup, const Options& o, const StageContext& context) {
  const size_t n = soup.points.size();
  std::vector<std::vector<int32_t>> neighbours(n);
  for (const auto& f : soup.faces)
    for (size_t c = 0; c < f.size(); ++c) {
      neighbours[size_t(f[c])].push_back(f[(c + 1) % f.size()]);
      neighbours[size_t(f[(c + 1) % f.size()])].push_back(f[c]);
    }
  for (auto& list : neighbours) {
    std::sort(list.begin(), list.end());
    list.erase(std::unique(list.begin(), list.end()), list.end());
  }
  std::vector<Eigen::Vector3d> laplacian(n);
  auto step = [&](double factor) {
    for (size_t v = 0; v < n; ++v) {
      Eigen::Vector3d mean = Eigen::Vector3d::Zero();
      for (int32_t w : neighbours[v]) mean += soup.points[size_t(w)];
      laplacian[v] = neighbours[v].empty() ? Eigen::Vector3d::Zero()
                                           : Eigen::Vector3d(mean / double(neighbours[v].size()) -
                                                             soup.points[v]);
    }
    for (size_t v = 0; v < n; ++v) soup.points[v] += factor * laplacian[v];
  };
  for (int it = 0; it < o.smoothing_iterations; ++it) {
    context.cancel.throw_if_cancelled(kStage);
    step(o.smoothing_lambda);
    step(o.smoothing_mu);
  }
}

int64_t count_self_intersections(const SurfaceMesh& sm) {
  std::vector<std::pair<SurfaceMesh::Face_index, SurfaceMesh::Face_index>> pairs;
  PMP::self_intersections<CGAL::Parallel_if_available_tag>(faces(sm), sm,
                                                          std::back_inserter(pairs));
  return int64_t(pairs.size());
}

void validate_options(const Options& o) {
  if (o.target_edge_length && !(*o.target_edge_length > 0 && std::isfinite(*o.target_edge_length)))
    throw InvalidInput(kStage, "target_edge_length must be > 0 mm, got " +
                                   std::to_string(*o.target_edge_length));
  if (!(o.voxel_size >= 0)) throw InvalidInput(kStage, "voxel_size must be >= 0 mm");
  if (o.smoothing_iterations < 0 || o.smoothing_iterations > 1000)
    throw InvalidInput(kStage, "smoothing_iterations must be in [0, 1000], got " +
                                   std::to_string(o.smoothing_iterations));
  if (!(o.smoothing_lambda > 0 && o.smoothing_lambda < 1))
    throw InvalidInput(kStage, "smoothing_lambda must be in (0, 1)");
  if (!(o.smoothing_mu < -o.smoothing_lambda && o.smoothing_mu > -1))
    throw InvalidInput(kStage, "smoothing_mu must be in (-1, -smoothing_lambda)");
  if (o.remeshing_iterations < 1 || o.remeshing_iterations > 100)
    throw InvalidInput(kStage, "remeshing_iterations must be in [1, 100]");
}

// The invariants of DESIGN §1 conditioning, on the raw soup; `what` names the input or output.
void expect_sphere(const mesh::Report& r, const std::string& what, bool internal) {
  std::string defect;
  if (r.faces == 0) defect = "has no faces";
  else if (!r.manifold)
    defect = "is non-manifold (" + std::to_string(r.non_manifold_edges) + " non-manifold edges, " +
             std::to_string(r.non_manifold_vertices) + " non-manifold vertices)";
  else if (!r.oriented)
    defect = "is not consistently oriented (" + std::to_string(r.inconsistently_oriented_edges) +
             " edges)";
  else if (r.components != 1)
    defect = "has " + std::to_string(r.components) + " components (one vessel tree expected)";
  else if (!r.closed)
    defect = "is not closed (" + std::to_string(r.boundary_loops) + " boundary loops)";
  else if (r.genus && *r.genus != 0)
    defect = "has genus " + std::to_string(*r.genus) + " (handles; a sphere is expected)";
  else if (r.degenerate_faces > 0)
    defect = "has " + std::to_string(r.degenerate_faces) + " degenerate faces";
  if (defect.empty()) return;
  if (internal) throw InternalError(kStage, what + " " + defect);
  throw InvalidInput(kStage, what + " " + defect);
}

mesh::Report topology(const PolygonSoup& soup) {
  mesh::ReportOptions ro;
  ro.self_intersections = false;
  return mesh::report(soup, nullptr, ro);
}

}  // namespace

Result run(const PolygonSoup& surface, const Options& options, const StageContext& context) {
  const auto start = Clock::now();
  validate_options(options);
  Result result;
  Stats& s = result.stats;
  PolygonSoup input = triangles_only(surface);
  s.vertices_in = int64_t(input.points.size());
  s.faces_in = int64_t(input.faces.size());
  auto checks = Clock::now();
  expect_sphere(topology(input), "input surface", false);
  s.seconds_checks += since(checks);
  context.progress(0.05, "smoothing");

  // 1. Taubin smoothing [17].
  auto t = Clock::now();
  PolygonSoup smoothed = input;
  smooth_taubin(smoothed, options, context);
  s.seconds_smoothing = since(t);

  // 2. Isotropic remeshing [18] to the target edge length.
  s.target_edge_length_automatic = !options.target_edge_length;
  s.target_edge_length = options.target_edge_length ? *options.target_edge_length
                         : options.voxel_size > 0    ? options.voxel_size
                                                     : mean_edge_length(input);
  context.progress(0.15, "remeshing");
  t = Clock::now();
  SurfaceMesh sm = to_surface_mesh(smoothed);
  checks = Clock::now();
  if (options.check_self_intersections) s.self_intersections_in = count_self_intersections(
      to_surface_mesh(input));
  s.seconds_checks += since(checks);
  t += Clock::now() - checks;
  for (int it = 0; it < options.remeshing_iterations; ++it) {
    context.cancel.throw_if_cancelled(kStage);
    PMP::isotropic_remeshing(faces(sm), s.target_edge_length, sm,
                             PMP::parameters::number_of_iterations(1)
                                 .number_of_relaxation_steps(3)
                                 .protect_constraints(false));
    context.progress(0.15 + 0.6 * (it + 1) / options.remeshing_iterations, "remeshing");
  }
  sm.collect_garbage();
  s.seconds_remeshing = since(t);

  // 3. Checks: topology, self-intersections, distance to the input.
  checks = Clock::now();
  PolygonSoup out = to_soup(sm);
  expect_sphere(topology(out), "remeshed surface", true);
  if (options.check_self_intersections) {
    s.self_intersections_out = count_self_intersections(sm);
    if (s.self_intersections_out > s.self_intersections_in)
      throw InternalError(kStage, "remeshing introduced self-intersections: " +
                                      std::to_string(s.self_intersections_in) + " before, " +
                                      std::to_string(s.self_intersections_out) + " after");
  }
  context.cancel.throw_if_cancelled(kStage);
  context.progress(0.85, "distance to input");
  const mesh::DistanceReport d = mesh::distance(out, input);
  s.hausdorff_to_input = d.hausdorff_to_ref;
  s.hausdorff_from_input = d.hausdorff_from_ref;
  s.hausdorff = d.hausdorff;
  s.mean_distance = d.mean_to_ref;
  s.seconds_checks += since(checks);

  s.vertices_out = int64_t(out.points.size());
  s.faces_out = int64_t(out.faces.size());
  s.mean_edge_length = mean_edge_length(out);
  result.mesh = mesh::to_trimesh(out);
  s.seconds = since(start);
  spdlog::debug("conditioning: {} -> {} vertices, target {:.3f} mm, mean edge {:.3f} mm, "
                "Hausdorff {:.3f} mm, {:.2f} s",
                s.vertices_in, s.vertices_out, s.target_edge_length, s.mean_edge_length,
                s.hausdorff, s.seconds);
  context.progress(1, "conditioned");
  return result;
}

SurfaceRepair prepare_surface(const PolygonSoup& surface, const StageContext& context) {
  SurfaceRepair repair;
  if (surface.faces.empty()) throw InvalidInput(kStage, "surface has no faces");
  PolygonSoup soup = triangles_only(surface, &repair.polygons_split, &repair.unreferenced_removed);
  const mesh::Report before = topology(soup);
  if (!before.manifold)
    throw InvalidInput(kStage, "surface is non-manifold: " +
                                   std::to_string(before.non_manifold_edges) +
                                   " non-manifold edges, " +
                                   std::to_string(before.non_manifold_vertices) +
                                   " non-manifold vertices");
  if (!before.oriented)
    throw InvalidInput(kStage, "surface is not consistently oriented: " +
                                   std::to_string(before.inconsistently_oriented_edges) +
                                   " edges are used twice in the same direction");
  if (before.components != 1)
    throw InvalidInput(kStage, "surface has " + std::to_string(before.components) +
                                   " components; one connected vessel tree is expected");
  if (before.degenerate_faces > 0)
    throw InvalidInput(kStage, "surface has " + std::to_string(before.degenerate_faces) +
                                   " degenerate faces (zero area or a repeated vertex)");
  if (before.genus && *before.genus != 0)
    throw InvalidInput(kStage, "surface has genus " + std::to_string(*before.genus) +
                                   " (handles); conditioning needs genus 0");

  SurfaceMesh sm = to_surface_mesh(soup);
  // Cap each open boundary loop (clipped vessel ends).
  std::vector<SurfaceMesh::Halfedge_index> loops;
  std::vector<bool> seen(sm.number_of_halfedges(), false);
  for (auto h : sm.halfedges()) {
    if (!sm.is_border(h) || seen[size_t(h)]) continue;
    loops.push_back(h);
    for (auto g : CGAL::halfedges_around_face(h, sm)) seen[size_t(g)] = true;
  }
  for (auto h : loops) {
    context.cancel.throw_if_cancelled(kStage);
    std::vector<SurfaceMesh::Face_index> added;
    std::vector<SurfaceMesh::Vertex_index> vertices;
    const bool faired = std::get<0>(PMP::triangulate_refine_and_fair_hole(
        sm, h, std::back_inserter(added), std::back_inserter(vertices)));
    if (!faired) spdlog::warn("conditioning: fairing a hole cap failed; cap kept unfaired");
    if (added.empty())
      throw InvalidInput(kStage, "an open boundary loop could not be capped");
    ++repair.holes_filled;
    repair.cap_faces += int64_t(added.size());
  }
  repair.surface = to_soup(sm);
  // Outward orientation: positive enclosed volume.
  double volume = 0;
  for (const auto& f : repair.surface.faces) {
    const auto& p = repair.surface.points;
    volume += p[size_t(f[0])].dot(p[size_t(f[1])].cross(p[size_t(f[2])]));
  }
  if (volume < 0)
    for (auto& f : repair.surface.faces) std::reverse(f.begin(), f.end());
  expect_sphere(topology(repair.surface), "capped surface", false);
  if (repair.holes_filled > 0)
    spdlog::info("conditioning: capped {} open ends with {} triangles", repair.holes_filled,
                 repair.cap_faces);
  return repair;
}

nlohmann::json to_json(const Stats& s) {
  return {{"vertices_in", s.vertices_in},
          {"faces_in", s.faces_in},
          {"vertices_out", s.vertices_out},
          {"faces_out", s.faces_out},
          {"target_edge_length", s.target_edge_length},
          {"target_edge_length_automatic", s.target_edge_length_automatic},
          {"mean_edge_length", s.mean_edge_length},
          {"hausdorff_to_input", s.hausdorff_to_input},
          {"hausdorff_from_input", s.hausdorff_from_input},
          {"hausdorff", s.hausdorff},
          {"mean_distance", s.mean_distance},
          {"self_intersections_in", s.self_intersections_in},
          {"self_intersections_out", s.self_intersections_out},
          {"seconds_smoothing", s.seconds_smoothing},
          {"seconds_remeshing", s.seconds_remeshing},
          {"seconds_checks", s.seconds_checks},
          {"seconds", s.seconds}};
}

}  // namespace angiomesh::conditioning
