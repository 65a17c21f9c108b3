// Mesh files chosen by extension, OBJ/OFF/STL readers and writers, and the conversions between the
// polygon soup and OpenMesh. PLY lives in io_ply.cpp, legacy VTK and VTP in io_vtk.cpp/io_vtp.cpp.
#include "angiomesh/mesh/io.h"

#include "angiomesh/mesh/io_internal.h"
#include "angiomesh/util/error.h"

#include <spdlog/spdlog.h>
#include <Eigen/Geometry>

#include <algorithm>
#include <array>
#include <cmath>
#include <fstream>
#include <unordered_map>
#include <unordered_set>

namespace angiomesh::mesh {
namespace detail {

void fail(const std::filesystem::path& path, const std::string& what) {
  throw InvalidInput("mesh", path.string() + ": " + what);
}

size_t Tokens::line_number() const {
  return 1 + static_cast<size_t>(std::count(text_.begin(), text_.begin() + pos_, '\n'));
}

bool parse_double(std::string_view token, double& value) {
  if (!token.empty() && token.front() == '+') token.remove_prefix(1);
  if (token.empty()) return false;
  const auto r = std::from_chars(token.data(), token.data() + token.size(), value);
  return r.ec == std::errc() && r.ptr == token.data() + token.size();
}

bool parse_int(std::string_view token, int64_t& value) {
  if (!token.empty() && token.front() == '+') token.remove_prefix(1);
  if (token.empty()) return false;
  const auto r = std::from_chars(token.data(), token.data() + token.size(), value);
  return r.ec == std::errc() && r.ptr == token.data() + token.size();
}

bool has_repeated_vertex(const std::vector<int32_t>& face) {
  if (face.size() <= 16) {
    for (size_t k = 0; k < face.size(); ++k) {
      for (size_t j = k + 1; j < face.size(); ++j) {
        if (face[k] == face[j]) return true;
      }
    }
    return false;
  }
  std::vector<int32_t> sorted = face;
  std::sort(sorted.begin(), sorted.end());
  return std::adjacent_find(sorted.begin(), sorted.end()) != sorted.end();
}

void validate(const PolygonSoup& soup, const std::filesystem::path& path) {
  for (size_t i = 0; i < soup.points.size(); ++i) {
    if (!soup.points[i].allFinite()) fail(path, "vertex " + std::to_string(i) + " is not finite");
  }
  const auto n = static_cast<int64_t>(soup.points.size());
  for (size_t f = 0; f < soup.faces.size(); ++f) {
    const auto& face = soup.faces[f];
    if (face.size() < 3) {
      fail(path, "face " + std::to_string(f) + " has " + std::to_string(face.size()) +
                     " vertices (at least 3 needed)");
    }
    for (const int32_t v : face) {
      if (v < 0 || v >= n) {
        fail(path, "face " + std::to_string(f) + " refers to vertex " + std::to_string(v) +
                       ", out of range [0, " + std::to_string(n) + ")");
      }
    }
  }
  for (const auto& [name, values] : soup.face_ints) {
    if (values.size() != soup.faces.size()) {
      fail(path, "face property '" + name + "' has " + std::to_string(values.size()) +
                     " values for " + std::to_string(soup.faces.size()) + " faces");
    }
  }
}

// ---------------------------------------------------------------------------------------------
// OBJ: "v x y z [w | r g b]", "f a b c …" with a, a/b, a//c, a/b/c and negative (relative)
// indices. Everything else (vt, vn, g, o, s, usemtl, l, p) is ignored.

PolygonSoup read_obj(std::string_view data, const std::filesystem::path& path) {
  PolygonSoup soup;
  Tokens lines(data);
  size_t line_no = 0;
  while (lines.remaining() > 0) {
    ++line_no;
    Tokens t(lines.line());
    const std::string_view key = t.next();
    if (key == "v") {
      Eigen::Vector3d p;
      for (int k = 0; k < 3; ++k) {
        if (!parse_double(t.next(), p[k])) {
          fail(path, "line " + std::to_string(line_no) + ": vertex needs three numbers");
        }
      }
      soup.points.push_back(p);
    } else if (key == "f") {
      std::vector<int32_t> face;
      for (std::string_view tok = t.next(); !tok.empty(); tok = t.next()) {
        const std::string_view index_text = tok.substr(0, tok.find('/'));
        int64_t index = 0;
        if (!parse_int(index_text, index) || index == 0) {
          fail(path,
               "line " + std::to_string(line_no) + ": bad face index '" + std::string(tok) + "'");
        }
        if (index < 0) index += static_cast<int64_t>(soup.points.size()) + 1;
        if (index < 1 || index > int64_t{1} << 31) {
          fail(path, "line " + std::to_string(line_no) + ": face index '" + std::string(tok) +
                         "' is out of range");
        }
        face.push_back(static_cast<int32_t>(index - 1));
      }
      if (face.size() < 3) {
        fail(path, "line " + std::to_string(line_no) + ": face with fewer than 3 vertices");
      }
      soup.faces.push_back(std::move(face));
    }
  }
  return soup;
}

std::string write_obj(const PolygonSoup& soup) {
  std::string out = "# angiomesh\n";
  out.reserve(soup.points.size() * 60 + soup.faces.size() * 30);
  for (const auto& p : soup.points) {
    out += "v ";
    for (int k = 0; k < 3; ++k) {
      append_number(out, p[k]);
      out += k < 2 ? ' ' : '\n';
    }
  }
  for (const auto& f : soup.faces) {
    out += 'f';
    for (const int32_t v : f) {
      out += ' ';
      append_number(out, int64_t{v} + 1);
    }
    out += '\n';
  }
  return out;
}

// ---------------------------------------------------------------------------------------------
// OFF: optional [ST][C][N][4]OFF header, counts, vertex lines (extra values such as colours
// ignored), face lines "n i1 … in [colour]". Comments start with '#'. Binary OFF is rejected.

PolygonSoup read_off(std::string_view data, const std::filesystem::path& path) {
  Tokens lines(data);
  size_t line_no = 0;
  // Next line with content, comments removed.
  auto content_line = [&]() -> std::string_view {
    while (lines.remaining() > 0) {
      ++line_no;
      std::string_view l = lines.line();
      l = l.substr(0, l.find('#'));
      Tokens probe(l);
      if (!probe.at_end()) return l;
    }
    fail(path, "unexpected end of file after line " + std::to_string(line_no));
  };
  Tokens header(content_line());
  std::string_view first = header.next();
  if (first.size() < 3 || first.substr(first.size() - 3) != "OFF") {
    fail(path, "does not start with an OFF header");
  }
  if (first.find('4') != std::string_view::npos || first.find("n") == 0) {
    fail(path, "only 3-D OFF files are supported, header '" + std::string(first) + "'");
  }
  std::string_view tok = header.next();
  if (tok == "BINARY") fail(path, "binary OFF is not supported");
  if (tok.empty()) {
    header = Tokens(content_line());
    tok = header.next();
  }
  int64_t nv = 0, nf = 0;
  if (!parse_int(tok, nv) || !parse_int(header.next(), nf) || nv < 0 || nf < 0) {
    fail(path, "bad vertex/face counts on line " + std::to_string(line_no));
  }
  // Each vertex needs at least "0 0 0\n" and each face "3 0 0 0\n"; bounds the reservations.
  if (nv > static_cast<int64_t>(data.size()) / 6 || nf > static_cast<int64_t>(data.size()) / 8) {
    fail(path, "header claims " + std::to_string(nv) + " vertices and " + std::to_string(nf) +
                   " faces, more than " + std::to_string(data.size()) + " bytes can hold");
  }
  PolygonSoup soup;
  soup.points.resize(static_cast<size_t>(nv));
  for (auto& p : soup.points) {
    Tokens t(content_line());
    for (int k = 0; k < 3; ++k) {
      if (!parse_double(t.next(), p[k])) {
        fail(path, "line " + std::to_string(line_no) + ": vertex needs three numbers");
      }
    }
  }
  soup.faces.resize(static_cast<size_t>(nf));
  for (auto& face : soup.faces) {
    Tokens t(content_line());
    int64_t n = 0;
    if (!parse_int(t.next(), n) || n < 3 || n > static_cast<int64_t>(data.size())) {
      fail(path, "line " + std::to_string(line_no) + ": bad face size");
    }
    face.resize(static_cast<size_t>(n));
    for (auto& v : face) {
      int64_t index = 0;
      if (!parse_int(t.next(), index) || index < 0 || index >= nv) {
        fail(path, "line " + std::to_string(line_no) + ": face index missing or out of range [0, " +
                       std::to_string(nv) + ")");
      }
      v = static_cast<int32_t>(index);
    }
  }
  return soup;
}

std::string write_off(const PolygonSoup& soup) {
  std::string out = "OFF\n";
  append_number(out, static_cast<int64_t>(soup.points.size()));
  out += ' ';
  append_number(out, static_cast<int64_t>(soup.faces.size()));
  out += " 0\n";
  for (const auto& p : soup.points) {
    for (int k = 0; k < 3; ++k) {
      append_number(out, p[k]);
      out += k < 2 ? ' ' : '\n';
    }
  }
  append_face_lines(out, soup);
  return out;
}

// ---------------------------------------------------------------------------------------------
// STL: binary when the size matches 84 + 50·n, else ASCII ("solid"). Corners with identical
// coordinates are merged so the soup is indexed (STL stores each triangle on its own).

namespace {

class Welder {
 public:
  explicit Welder(PolygonSoup& soup) : soup_(soup) {}
  int32_t add(const Eigen::Vector3d& p) {
    const Key key{p.x(), p.y(), p.z()};
    const auto [it, inserted] = index_.try_emplace(key, static_cast<int32_t>(soup_.points.size()));
    if (inserted) soup_.points.push_back(p);
    return it->second;
  }

 private:
  using Key = std::array<double, 3>;
  struct Hash {
    size_t operator()(const Key& k) const {
      size_t h = 0;
      for (const double d : k) {
        uint64_t bits = 0;
        const double z = d == 0 ? 0.0 : d;  // -0 and +0 are the same point
        std::memcpy(&bits, &z, sizeof bits);
        h ^= std::hash<uint64_t>{}(bits) + 0x9e3779b97f4a7c15ULL + (h << 6) + (h >> 2);
      }
      return h;
    }
  };
  PolygonSoup& soup_;
  std::unordered_map<Key, int32_t, Hash> index_;
};

}  // namespace

PolygonSoup read_stl(std::string_view data, const std::filesystem::path& path) {
  PolygonSoup soup;
  Welder welder(soup);
  if (data.size() >= 84) {
    uint32_t n = 0;
    std::memcpy(&n, data.data() + 80, 4);
    if (84 + 50 * static_cast<uint64_t>(n) == data.size()) {
      soup.faces.reserve(n);
      for (uint32_t i = 0; i < n; ++i) {
        const char* record = data.data() + 84 + 50 * static_cast<size_t>(i) + 12;
        std::vector<int32_t> face(3);
        for (int c = 0; c < 3; ++c) {
          float xyz[3];
          std::memcpy(xyz, record + 12 * c, 12);
          const Eigen::Vector3d p(xyz[0], xyz[1], xyz[2]);
          if (!p.allFinite()) fail(path, "triangle " + std::to_string(i) + " is not finite");
          face[c] = welder.add(p);
        }
        soup.faces.push_back(std::move(face));
      }
      return soup;
    }
  }
  Tokens t(data);
  if (t.next() != "solid") {
    uint32_t n = 0;
    if (data.size() >= 84) std::memcpy(&n, data.data() + 80, 4);
    fail(path, "neither ASCII STL (no 'solid') nor binary STL (header claims " + std::to_string(n) +
                   " triangles = " + std::to_string(84 + 50 * uint64_t{n}) + " bytes, file has " +
                   std::to_string(data.size()) + ")");
  }
  t.line();  // the solid's name
  std::vector<int32_t> loop;
  bool in_loop = false;
  for (std::string_view tok = t.next(); !tok.empty(); tok = t.next()) {
    double number = 0;
    if (tok == "loop") {
      in_loop = true;
      loop.clear();
    } else if (tok == "vertex") {
      if (!in_loop) fail(path, "line " + std::to_string(t.line_number()) + ": vertex outside loop");
      Eigen::Vector3d p;
      for (int k = 0; k < 3; ++k) {
        if (!parse_double(t.next(), p[k])) {
          fail(path, "line " + std::to_string(t.line_number()) + ": vertex needs three numbers");
        }
      }
      if (!p.allFinite()) fail(path, "line " + std::to_string(t.line_number()) + ": not finite");
      loop.push_back(welder.add(p));
    } else if (tok == "endloop") {
      if (!in_loop || loop.size() < 3) {
        fail(path,
             "line " + std::to_string(t.line_number()) + ": facet with fewer than 3 vertices");
      }
      soup.faces.push_back(loop);
      in_loop = false;
    } else if (tok == "endsolid" || tok == "solid") {
      t.line();  // the solid's name
    } else if (tok != "facet" && tok != "normal" && tok != "outer" && tok != "endfacet" &&
               !parse_double(tok, number)) {
      fail(path, "line " + std::to_string(t.line_number()) + ": '" +
                     std::string(tok.substr(0, 40)) + "' is not ASCII STL (truncated binary STL?)");
    }
  }
  if (in_loop) fail(path, "truncated: facet without endloop");
  return soup;
}

std::string write_stl(const PolygonSoup& soup) {
  size_t triangles = 0;
  for (const auto& f : soup.faces) triangles += f.size() >= 3 ? f.size() - 2 : 0;
  if (triangles > UINT32_MAX) {
    throw InvalidInput("mesh",
                       "STL holds at most 2^32-1 triangles, mesh has " + std::to_string(triangles));
  }
  std::string out(80, ' ');
  const std::string_view title = "binary STL written by angiomesh";
  std::copy(title.begin(), title.end(), out.begin());
  out.reserve(84 + 50 * triangles);
  append_binary(out, static_cast<uint32_t>(triangles));
  for (const auto& f : soup.faces) {
    for (size_t k = 1; k + 1 < f.size(); ++k) {
      const Eigen::Vector3d& a = soup.points[f[0]];
      const Eigen::Vector3d& b = soup.points[f[k]];
      const Eigen::Vector3d& c = soup.points[f[k + 1]];
      const Eigen::Vector3d n = (b - a).cross(c - a).normalized();
      for (const Eigen::Vector3d* p : {&n, &a, &b, &c}) {
        for (int i = 0; i < 3; ++i)
          append_binary(out, std::isfinite((*p)[i]) ? float((*p)[i]) : 0.f);
      }
      append_binary(out, uint16_t{0});
    }
  }
  return out;
}

}  // namespace detail

// ---------------------------------------------------------------------------------------------

namespace {

enum class Format { kObj, kPly, kOff, kVtk, kVtp, kStl };

Format format_of(const std::filesystem::path& path) {
  std::string ext = path.extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(),
                 [](unsigned char c) { return std::tolower(c); });
  if (ext == ".obj") return Format::kObj;
  if (ext == ".ply") return Format::kPly;
  if (ext == ".off") return Format::kOff;
  if (ext == ".vtk") return Format::kVtk;
  if (ext == ".vtp") return Format::kVtp;
  if (ext == ".stl") return Format::kStl;
  detail::fail(path, "unknown mesh extension '" + ext + "' (known: .obj .ply .off .vtk .vtp .stl)");
}

std::string read_bytes(const std::filesystem::path& path) {
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec)) {
    throw Error(ErrorCode::kNotFound, "mesh", path.string() + ": no such file");
  }
  std::ifstream in(path, std::ios::binary);
  if (!in) throw Error(ErrorCode::kNotFound, "mesh", path.string() + ": cannot be opened");
  in.seekg(0, std::ios::end);
  const auto size = static_cast<size_t>(in.tellg());
  in.seekg(0);
  std::string bytes(size, '\0');
  in.read(bytes.data(), static_cast<std::streamsize>(size));
  if (static_cast<size_t>(in.gcount()) != size) detail::fail(path, "read error");
  return bytes;
}

// OpenMesh int face properties "f:<name>" <-> face_ints["<name>"].
template <typename Mesh>
void copy_face_ints_to_mesh(const PolygonSoup& soup,
                            const std::vector<typename Mesh::FaceHandle>& fh, Mesh& mesh) {
  for (const auto& [name, values] : soup.face_ints) {
    OpenMesh::FPropHandleT<int> prop;
    const std::string prop_name = "f:" + name;
    if (!mesh.get_property_handle(prop, prop_name)) mesh.add_property(prop, prop_name);
    for (size_t f = 0; f < fh.size() && f < values.size(); ++f) {
      if (fh[f].is_valid()) mesh.property(prop, fh[f]) = values[f];
    }
  }
}

template <typename Mesh>
Mesh to_openmesh(const PolygonSoup& soup, const char* what) {
  detail::validate(soup, what);
  Mesh mesh;
  mesh.reserve(soup.points.size(), soup.faces.size() * 2, soup.faces.size());
  for (const auto& p : soup.points) mesh.add_vertex(typename Mesh::Point(p.x(), p.y(), p.z()));
  // OpenMesh refuses faces that would make a complex edge or vertex (and logs each to omerr);
  // faces with a repeated vertex or a half-edge an earlier face already uses are refused here,
  // in the same order, without the noise.
  std::unordered_set<uint64_t> used;
  used.reserve(soup.faces.size() * 4);
  auto half_edge = [](int32_t a, int32_t b) { return (uint64_t(uint32_t(a)) << 32) | uint32_t(b); };
  std::vector<typename Mesh::FaceHandle> handles(soup.faces.size());
  std::vector<typename Mesh::VertexHandle> vh;
  size_t refused = 0;
  for (size_t i = 0; i < soup.faces.size(); ++i) {
    const auto& f = soup.faces[i];
    bool ok = !detail::has_repeated_vertex(f);
    for (size_t k = 0; k < f.size() && ok; ++k) {
      ok = used.count(half_edge(f[k], f[(k + 1) % f.size()])) == 0;
    }
    if (ok) {
      vh.clear();
      for (const int32_t v : f) vh.emplace_back(v);
      handles[i] = mesh.add_face(vh);
      ok = handles[i].is_valid();
    }
    if (ok) {
      for (size_t k = 0; k < f.size(); ++k) used.insert(half_edge(f[k], f[(k + 1) % f.size()]));
    }
    refused += ok ? 0 : 1;
  }
  if (refused > 0) {
    throw InvalidInput("mesh", std::string(what) + ": " + std::to_string(refused) + " of " +
                                   std::to_string(soup.faces.size()) +
                                   " faces cannot be added (non-manifold edge or vertex, "
                                   "inconsistent orientation or repeated vertex)");
  }
  copy_face_ints_to_mesh(soup, handles, mesh);
  return mesh;
}

template <typename Mesh>
PolygonSoup soup_of(const Mesh& mesh) {
  PolygonSoup soup;
  std::vector<int32_t> index(mesh.n_vertices(), -1);
  for (const auto v : mesh.vertices()) {
    index[v.idx()] = static_cast<int32_t>(soup.points.size());
    const auto& p = mesh.point(v);
    soup.points.emplace_back(p[0], p[1], p[2]);
  }
  std::vector<typename Mesh::FaceHandle> faces;
  for (const auto f : mesh.faces()) {
    std::vector<int32_t> face;
    for (const auto v : mesh.fv_range(f)) face.push_back(index[v.idx()]);
    soup.faces.push_back(std::move(face));
    faces.push_back(f);
  }
  for (auto it = mesh.fprops_begin(); it != mesh.fprops_end(); ++it) {
    const auto* prop = dynamic_cast<const OpenMesh::PropertyT<int>*>(*it);
    if (prop == nullptr || prop->name().rfind("f:", 0) != 0) continue;
    auto& values = soup.face_ints[prop->name().substr(2)];
    values.reserve(faces.size());
    for (const auto f : faces) values.push_back((*prop)[f.idx()]);
  }
  return soup;
}

}  // namespace

PolygonSoup read(const std::filesystem::path& path) {
  const Format format = format_of(path);
  const std::string bytes = read_bytes(path);
  PolygonSoup soup;
  switch (format) {
    case Format::kObj:
      soup = detail::read_obj(bytes, path);
      break;
    case Format::kPly:
      soup = detail::read_ply(bytes, path);
      break;
    case Format::kOff:
      soup = detail::read_off(bytes, path);
      break;
    case Format::kVtk:
      soup = detail::read_vtk(bytes, path);
      break;
    case Format::kVtp:
      soup = detail::read_vtp(bytes, path);
      break;
    case Format::kStl:
      soup = detail::read_stl(bytes, path);
      break;
  }
  detail::validate(soup, path);
  if (soup.faces.empty()) detail::fail(path, "has no faces");
  spdlog::debug("read {}: {} vertices, {} faces", path.string(), soup.vertex_count(),
                soup.face_count());
  return soup;
}

void write(const PolygonSoup& soup, const std::filesystem::path& path) {
  const Format format = format_of(path);
  detail::validate(soup, "mesh to write to " + path.string());
  std::string bytes;
  switch (format) {
    case Format::kObj:
      bytes = detail::write_obj(soup);
      break;
    case Format::kPly:
      bytes = detail::write_ply(soup);
      break;
    case Format::kOff:
      bytes = detail::write_off(soup);
      break;
    case Format::kVtk:
      bytes = detail::write_vtk(soup);
      break;
    case Format::kVtp:
      bytes = detail::write_vtp(soup);
      break;
    case Format::kStl:
      bytes = detail::write_stl(soup);
      break;
  }
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) detail::fail(path, "cannot be opened for writing");
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  out.close();
  if (!out) detail::fail(path, "write failed");
}

TriMesh to_trimesh(const PolygonSoup& soup) {
  const bool triangles = std::all_of(soup.faces.begin(), soup.faces.end(),
                                     [](const auto& f) { return f.size() == 3; });
  if (triangles) return to_openmesh<TriMesh>(soup, "to_trimesh");
  // Polygons are fan-triangulated; each triangle keeps its polygon's face_ints.
  detail::validate(soup, "to_trimesh");
  PolygonSoup tri;
  tri.points = soup.points;
  std::vector<size_t> source;
  for (size_t f = 0; f < soup.faces.size(); ++f) {
    const auto& face = soup.faces[f];
    for (size_t k = 1; k + 1 < face.size(); ++k) {
      tri.faces.push_back({face[0], face[k], face[k + 1]});
      source.push_back(f);
    }
  }
  for (const auto& [name, values] : soup.face_ints) {
    auto& out = tri.face_ints[name];
    for (const size_t f : source) out.push_back(values[f]);
  }
  return to_openmesh<TriMesh>(tri, "to_trimesh");
}

PolyMesh to_polymesh(const PolygonSoup& soup) {
  return to_openmesh<PolyMesh>(soup, "to_polymesh");
}
PolygonSoup to_soup(const TriMesh& mesh) {
  return soup_of(mesh);
}
PolygonSoup to_soup(const PolyMesh& mesh) {
  return soup_of(mesh);
}

}  // namespace angiomesh::mesh
