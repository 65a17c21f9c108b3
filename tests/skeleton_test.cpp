// Stage 5: mesh-contraction skeleton, tree rules and radii (core/skeleton/skeleton.h), against the
// phantoms' truth graphs and VMTK's centre lines of the aorta.
#include "angiomesh/skeleton/skeleton.h"
#include "angiomesh/conditioning/conditioning.h"
#include "angiomesh/isosurface/isosurface.h"
#include "angiomesh/levelset/levelset.h"
#include "angiomesh/mesh/io.h"
#include "angiomesh/phantom/phantom.h"
#include "angiomesh/util/error.h"
#include "angiomesh/volume/io.h"
#include "support/test_support.h"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <zlib.h>

#include <algorithm>
#include <cctype>
#include <cstring>
#include <iterator>
#include <cmath>
#include <fstream>
#include <map>
#include <memory>
#include <numeric>
#include <sstream>

namespace angiomesh {
namespace {

using Eigen::Vector3d;

struct Case {
  phantom::Phantom phantom;
  TriMesh mesh;
  skeleton::Result result;
};

Case make_case(phantom::Preset preset) {
  phantom::Options o;
  o.preset = preset;
  Case c{phantom::generate(o), {}, {}};
  volume::normalize(c.phantom.volume);
  const auto ls = levelset::run(c.phantom.volume, {levelset::automatic_seed(c.phantom.volume)});
  conditioning::Options co;
  co.voxel_size = c.phantom.volume.spacing.mean();
  co.check_self_intersections = false;
  c.mesh = conditioning::run(isosurface::run(c.phantom.volume, ls).mesh, co).mesh;
  c.result = skeleton::run(c.mesh);
  return c;
}

const Case& cached(phantom::Preset preset) {
  static std::map<phantom::Preset, Case> cases;
  auto it = cases.find(preset);
  if (it == cases.end()) it = cases.emplace(preset, make_case(preset)).first;
  return it->second;
}

const std::vector<phantom::Preset> kPresets = {phantom::Preset::kTree, phantom::Preset::kStenosis,
                                               phantom::Preset::kTortuous};

// Closest point on the truth centre line (edges as segments) and the radius interpolated there.
struct Closest {
  double distance = 1e300;
  double radius = 0;
  Vector3d point;
};
Closest closest(const phantom::Truth& t, const Vector3d& p) {
  Closest best;
  for (const auto& e : t.edges) {
    const auto& a = t.nodes[size_t(e.a)];
    const auto& b = t.nodes[size_t(e.b)];
    const Vector3d ab = b.position - a.position;
    const double s = std::clamp((p - a.position).dot(ab) / ab.squaredNorm(), 0.0, 1.0);
    const Vector3d q = a.position + s * ab;
    const double d = (p - q).norm();
    if (d < best.distance) best = {d, (1 - s) * a.radius + s * b.radius, q};
  }
  return best;
}

std::vector<int> truth_degrees(const phantom::Truth& t) {
  std::vector<int> d(t.nodes.size(), 0);
  for (const auto& e : t.edges) ++d[size_t(e.a)], ++d[size_t(e.b)];
  return d;
}

std::string name(phantom::Preset p) { return phantom::to_string(p); }

TEST(SkeletonTest, IsATreeOnEveryPhantom) {
  for (auto preset : kPresets) {
    const auto& s = cached(preset).result.skeleton;
    ASSERT_FALSE(s.nodes.empty()) << name(preset);
    EXPECT_EQ(int64_t(s.nodes.size()) - int64_t(s.edges.size()), 1) << name(preset) << ": V - E = 1";
    // Connected: a traversal from node 0 reaches every node.
    std::vector<std::vector<int>> adj(s.nodes.size());
    for (const auto& e : s.edges) adj[size_t(e.a)].push_back(e.b), adj[size_t(e.b)].push_back(e.a);
    std::vector<bool> seen(s.nodes.size(), false);
    std::vector<int> stack{0};
    seen[0] = true;
    size_t reached = 1;
    while (!stack.empty()) {
      const int v = stack.back();
      stack.pop_back();
      for (int w : adj[size_t(v)])
        if (!seen[size_t(w)]) seen[size_t(w)] = true, ++reached, stack.push_back(w);
    }
    EXPECT_EQ(reached, s.nodes.size()) << name(preset) << ": connected";
  }
}

TEST(SkeletonTest, ParentVerticesPartitionTheMesh) {
  for (auto preset : kPresets) {
    const auto& c = cached(preset);
    std::vector<int> owner(c.mesh.n_vertices(), 0);
    for (const auto& n : c.result.skeleton.nodes)
      for (int32_t v : n.parents) ++owner[size_t(v)];
    EXPECT_TRUE(std::all_of(owner.begin(), owner.end(), [](int k) { return k == 1; }))
        << name(preset) << ": every mesh vertex is a parent of exactly one node";
  }
}

TEST(SkeletonTest, JunctionsAndEndpointsMatchTheTruthGraph) {
  for (auto preset : kPresets) {
    const auto& c = cached(preset);
    const auto& t = c.phantom.truth;
    const auto td = truth_degrees(t);
    const auto sd = c.result.skeleton.degrees();
    const auto junctions = [](const std::vector<int>& d) {
      return std::count_if(d.begin(), d.end(), [](int k) { return k >= 3; });
    };
    EXPECT_EQ(junctions(sd), junctions(td)) << name(preset) << ": junction count";
    EXPECT_EQ(std::count(sd.begin(), sd.end(), 1), std::count(td.begin(), td.end(), 1))
        << name(preset) << ": endpoint count";
    for (size_t i = 0; i < sd.size(); ++i) {
      if (sd[i] < 3) continue;
      const Vector3d& p = c.result.skeleton.nodes[i].position;
      double best = 1e300, radius = 0;
      Vector3d truth_position;
      for (size_t k = 0; k < td.size(); ++k)
        if (td[k] >= 3) {
          const double d = (t.nodes[k].position - p).norm();
          if (d < best) best = d, radius = t.nodes[k].radius, truth_position = t.nodes[k].position;
        }
      EXPECT_LE(best, radius) << name(preset) << ": junction " << i << " at "
                              << p.transpose() << " within one radius of "
                              << truth_position.transpose();
    }
  }
}

TEST(SkeletonTest, NodesLieOnTheTrueCentreLine) {
  for (auto preset : kPresets) {
    const auto& c = cached(preset);
    double sum = 0;
    for (const auto& n : c.result.skeleton.nodes) {
      const auto q = closest(c.phantom.truth, n.position);
      sum += q.distance / q.radius;
    }
    const double mean = sum / double(c.result.skeleton.nodes.size());
    EXPECT_LE(mean, 0.25) << name(preset) << ": mean distance / local radius";
    std::cout << name(preset) << ": mean centre-line distance " << mean << " x radius\n";
  }
}

TEST(SkeletonTest, RadiiMatchTheTruthOnStraightParts) {
  for (auto preset : kPresets) {
    const auto& c = cached(preset);
    const auto& t = c.phantom.truth;
    const auto td = truth_degrees(t);
    const auto& s = c.result.skeleton;
    double sum = 0;
    int64_t n = 0, within = 0;
    for (const auto& e : s.edges) {
      const Vector3d mid = 0.5 * (s.nodes[size_t(e.a)].position + s.nodes[size_t(e.b)].position);
      const auto q = closest(t, mid);
      // Straight parts: away (3 radii) from junctions and endpoints of the truth graph.
      bool straight = true;
      for (size_t k = 0; k < td.size(); ++k)
        if (td[k] != 2 && (t.nodes[k].position - q.point).norm() < 3 * t.nodes[k].radius)
          straight = false;
      if (!straight) continue;
      const double err = std::abs(e.radius - q.radius) / q.radius;
      sum += err;
      ++n;
      within += err <= 0.15;
    }
    ASSERT_GT(n, 5) << name(preset) << ": straight edges to compare";
    EXPECT_LE(sum / double(n), 0.15) << name(preset) << ": mean relative radius error";
    EXPECT_GE(double(within) / double(n), 0.9) << name(preset) << ": edges within 15 %";
    std::cout << name(preset) << ": radius error mean " << sum / double(n) << ", "
              << within << "/" << n << " within 15 %\n";
  }
}

TEST(SkeletonTest, ReportsItsSteps) {
  for (auto preset : kPresets) {
    const auto& st = cached(preset).result.stats;
    EXPECT_EQ(st.nodes, int64_t(cached(preset).result.skeleton.nodes.size()));
    EXPECT_GT(st.iterations, 0);
    std::cout << name(preset) << ": " << st.vertices << " vertices (contracted "
              << st.contraction_vertices << "), " << st.iterations << " steps, " << st.raw_nodes
              << " raw nodes -> " << st.nodes << " nodes; cycles broken " << st.cycles_broken
              << ", pruned " << st.branches_pruned << ", merged " << st.junctions_merged << "; "
              << st.seconds << " s\n";
  }
}

TEST(SkeletonTest, CoarseContractionKeepsTheTopologyOfTheFullOne) {
  const auto& c = cached(phantom::Preset::kTree);
  skeleton::Options o;
  o.max_contraction_vertices = 2500;  // forces a coarse copy on the phantom's mesh
  const auto coarse = skeleton::run(c.mesh, o);
  ASSERT_LT(coarse.stats.contraction_vertices, int64_t(c.mesh.n_vertices()));
  EXPECT_EQ(coarse.stats.junctions, c.result.stats.junctions);
  EXPECT_EQ(coarse.stats.endpoints, c.result.stats.endpoints);
  size_t parents = 0;
  for (const auto& n : coarse.skeleton.nodes) parents += n.parents.size();
  EXPECT_EQ(parents, c.mesh.n_vertices()) << "parents mapped back onto the full mesh";
}

TEST(SkeletonTest, WritesJsonAndVtkPolylineWithRadii) {
  const auto& s = cached(phantom::Preset::kStenosis).result.skeleton;
  const auto j = skeleton::to_json(s);
  ASSERT_EQ(j["nodes"].size(), s.nodes.size());
  ASSERT_EQ(j["edges"].size(), s.edges.size());
  const auto deg = s.degrees();
  EXPECT_EQ(j["nodes"][0]["degree"].get<int>(), deg[0]);
  EXPECT_DOUBLE_EQ(j["nodes"][0]["radius"].get<double>(), s.nodes[0].radius);
  EXPECT_EQ(j["edges"][0]["a"].get<int>(), s.edges[0].a);
  const std::string vtk = skeleton::to_vtk(s);
  std::istringstream in(vtk);
  std::string line;
  std::getline(in, line);
  EXPECT_EQ(line, "# vtk DataFile Version 3.0");
  EXPECT_NE(vtk.find("POINTS " + std::to_string(s.nodes.size()) + " double"), std::string::npos);
  EXPECT_NE(vtk.find("LINES " + std::to_string(s.edges.size()) + " " +
                     std::to_string(3 * s.edges.size())),
            std::string::npos);
  EXPECT_NE(vtk.find("POINT_DATA " + std::to_string(s.nodes.size()) + "\nSCALARS radius double"),
            std::string::npos);
}

// The skeleton is a function of its input, not of the heap: CGAL orders its collapses by handle
// addresses, so the contraction runs in an address-ordered arena (skeleton_mcf.cpp). Here the
// second run starts on a heap full of holes of every size, which moved CGAL's handles (and so
// changed the skeleton) before the arena.
TEST(SkeletonTest, DoesNotDependOnTheStateOfTheHeap) {
  const auto& c = cached(phantom::Preset::kTree);
  std::vector<std::unique_ptr<char[]>> blocks;
  uint32_t x = 12345;
  for (int i = 0; i < 20000; ++i) {
    x = x * 1664525u + 1013904223u;
    blocks.emplace_back(new char[16 + (x >> 22)]);  // 16 B .. 1 KiB
  }
  for (size_t i = 0; i < blocks.size(); i += 2) blocks[i].reset();
  const auto again = skeleton::run(c.mesh);
  const auto& a = c.result.skeleton;
  const auto& b = again.skeleton;
  ASSERT_EQ(a.nodes.size(), b.nodes.size());
  ASSERT_EQ(a.edges.size(), b.edges.size());
  for (size_t i = 0; i < a.nodes.size(); ++i) {
    EXPECT_EQ(a.nodes[i].position, b.nodes[i].position) << "node " << i;
    EXPECT_EQ(a.nodes[i].parents, b.nodes[i].parents) << "node " << i;
  }
  for (size_t i = 0; i < a.edges.size(); ++i)
    EXPECT_TRUE(a.edges[i].a == b.edges[i].a && a.edges[i].b == b.edges[i].b) << "edge " << i;
}

TEST(SkeletonTest, RejectsAnEmptyMeshAndBadOptions) {
  EXPECT_THROW(skeleton::run(TriMesh{}), InvalidInput);
  skeleton::Options o;
  o.prune_factor = -1;
  EXPECT_THROW(skeleton::run(cached(phantom::Preset::kStenosis).mesh, o), InvalidInput);
}

// VMTK centre lines: a small reader for polyline VTP files as VMTK writes them (XML, "binary"
// DataArrays with UInt32 headers, optionally zlib-compressed). mesh::read reads polygons only.
std::string base64_decode(std::string_view text) {
  std::string out;
  uint32_t buffer = 0;
  int bits = 0;
  for (char ch : text) {
    int v;
    if (ch >= 'A' && ch <= 'Z') v = ch - 'A';
    else if (ch >= 'a' && ch <= 'z') v = ch - 'a' + 26;
    else if (ch >= '0' && ch <= '9') v = ch - '0' + 52;
    else if (ch == '+') v = 62;
    else if (ch == '/') v = 63;
    else continue;  // '=' padding, whitespace
    buffer = (buffer << 6) | uint32_t(v);
    bits += 6;
    if (bits >= 8) {
      bits -= 8;
      out.push_back(char((buffer >> bits) & 0xff));
    }
  }
  return out;
}

uint32_t u32(const std::string& bytes, size_t i) {
  uint32_t v;
  std::memcpy(&v, bytes.data() + 4 * i, 4);
  return v;
}

// The decoded bytes of one binary DataArray's text.
std::string decode_array(std::string text, bool compressed) {
  text.erase(std::remove_if(text.begin(), text.end(), [](char c) { return std::isspace(c); }),
             text.end());
  if (!compressed) return base64_decode(text).substr(4);
  // Header [blocks, block size, last size, compressed sizes…] is base64-encoded on its own.
  const uint32_t blocks = u32(base64_decode(text.substr(0, 8)), 0);
  const size_t header_chars = ((3 + blocks) * 4 + 2) / 3 * 4;
  const std::string header = base64_decode(text.substr(0, header_chars));
  const std::string data = base64_decode(text.substr(header_chars));
  std::string out;
  size_t offset = 0;
  for (uint32_t b = 0; b < blocks; ++b) {
    const uLongf size_in = u32(header, 3 + b);
    uLongf size_out = (b + 1 == blocks && u32(header, 2) != 0) ? u32(header, 2) : u32(header, 1);
    std::string block(size_out, '\0');
    if (uncompress(reinterpret_cast<Bytef*>(block.data()), &size_out,
                   reinterpret_cast<const Bytef*>(data.data() + offset), size_in) != Z_OK)
      return {};
    out += block.substr(0, size_out);
    offset += size_in;
  }
  return out;
}

// The text of the DataArray whose opening tag contains `marker`, and whether it is Float32.
std::pair<std::string, bool> array_text(const std::string& xml, size_t from,
                                        const std::string& marker) {
  const size_t tag = xml.find(marker, from);
  if (tag == std::string::npos) return {};
  const size_t open = xml.rfind("<DataArray", tag);
  const size_t body = xml.find('>', tag) + 1;
  const size_t close = xml.find("</DataArray>", body);
  const std::string head = xml.substr(open, body - open);
  return {xml.substr(body, close - body), head.find("Float32") != std::string::npos};
}

std::vector<double> as_doubles(const std::string& bytes, bool float32) {
  std::vector<double> v;
  if (float32) {
    for (size_t i = 0; i + 4 <= bytes.size(); i += 4) {
      float f;
      std::memcpy(&f, bytes.data() + i, 4);
      v.push_back(f);
    }
  } else {
    for (size_t i = 0; i + 8 <= bytes.size(); i += 8) {
      double d;
      std::memcpy(&d, bytes.data() + i, 8);
      v.push_back(d);
    }
  }
  return v;
}

// Points with their MaximumInscribedSphereRadius.
std::vector<std::pair<Vector3d, double>> read_centerline(const std::filesystem::path& vtp) {
  std::ifstream in(vtp, std::ios::binary);
  const std::string xml((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const bool compressed = xml.find("vtkZLibDataCompressor") != std::string::npos;
  const auto [radius_text, radius_f32] = array_text(xml, 0, "Name=\"MaximumInscribedSphereRadius\"");
  const auto [points_text, points_f32] =
      array_text(xml, xml.find("<Points>"), "NumberOfComponents=\"3\"");
  const auto radii = as_doubles(decode_array(radius_text, compressed), radius_f32);
  const auto coords = as_doubles(decode_array(points_text, compressed), points_f32);
  std::vector<std::pair<Vector3d, double>> points;
  for (size_t i = 0; i < radii.size() && 3 * i + 2 < coords.size(); ++i)
    points.push_back({{coords[3 * i], coords[3 * i + 1], coords[3 * i + 2]}, radii[i]});
  return points;
}

TEST(SkeletonTest, FollowsVmtkCentreLinesOfTheAorta) {
  ANGIOMESH_REQUIRE_SHARED_DATA(data);
  const auto line = read_centerline(data / "vmtk-aorta-mra" / "aorta-centerline.vtp");
  ASSERT_EQ(line.size(), 409u) << "VMTK's centre-line points with radii";
  EXPECT_NEAR(std::min_element(line.begin(), line.end(), [](auto& a, auto& b) {
                return a.second < b.second;
              })->second, 2.776, 1e-3) << "MaximumInscribedSphereRadius range as in SOURCE.txt";
  const auto surface = conditioning::prepare_surface(
      mesh::read(data / "vmtk-aorta-mra" / "aorta-surface.vtp"));
  const TriMesh m = mesh::to_trimesh(surface.surface);
  const auto r = skeleton::run(m);
  EXPECT_LT(r.stats.seconds, 8) << "skeleton budget";
  EXPECT_EQ(r.stats.junctions, 1) << "the iliac bifurcation";
  EXPECT_EQ(r.stats.endpoints, 3) << "inlet and two iliac outlets";
  // Distance of our nodes to VMTK's polyline points (spaced ~0.3 mm) and radius there.
  double dist = 0, ratio = 0;
  int64_t n = 0;
  std::vector<double> ratios;
  for (const auto& node : r.skeleton.nodes) {
    double best = 1e300, vr = 0;
    for (const auto& [p, radius] : line) {
      const double d = (p - node.position).norm();
      if (d < best) best = d, vr = radius;
    }
    if (best > 2 * vr) continue;  // beyond VMTK's end points (caps)
    dist += best;
    ratio += node.radius / vr;
    ratios.push_back(node.radius / vr);
    ++n;
  }
  ASSERT_GT(n, 10);
  std::sort(ratios.begin(), ratios.end());
  std::cout << "aorta: " << r.stats.nodes << " nodes, " << n << " compared, mean distance to VMTK "
            << dist / double(n) << " mm, radius / MaximumInscribedSphereRadius mean "
            << ratio / double(n) << " median " << ratios[ratios.size() / 2] << ", "
            << r.stats.seconds << " s\n";
  EXPECT_LT(dist / double(n), 1.5) << "mean distance to VMTK's centre lines, mm";
  EXPECT_NEAR(ratios[ratios.size() / 2], 1.0, 0.25) << "median radius ratio";
}

}  // namespace
}  // namespace angiomesh
