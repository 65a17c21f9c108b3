// Legacy VTK polydata (.vtk), ASCII: POINTS, POLYGONS and TRIANGLE_STRIPS in both the classic
// ("n size" + "k i1 … ik") and the 5.x (OFFSETS/CONNECTIVITY) cell layout. Single-component
// integer CELL_DATA arrays (SCALARS or FIELD) become face_ints. Binary legacy files are refused
// with a clear message (VTP covers binary data).
#include "angiomesh/mesh/io_internal.h"
#include "angiomesh/util/error.h"

#include <algorithm>

namespace angiomesh::mesh::detail {

void append_vtk_cells(const std::vector<int64_t>& offsets, const std::vector<int64_t>& connectivity,
                      bool strips, int64_t first_cell, PolygonSoup& soup,
                      std::vector<int64_t>& face_cell, const std::filesystem::path& path) {
  const auto n_points = static_cast<int64_t>(soup.points.size());
  if (offsets.empty() || offsets.front() != 0 ||
      offsets.back() != static_cast<int64_t>(connectivity.size())) {
    fail(path, "cell offsets do not match the connectivity (" +
                   std::to_string(connectivity.size()) + " entries)");
  }
  for (const int64_t v : connectivity) {
    if (v < 0 || v >= n_points) {
      fail(path, "cell refers to point " + std::to_string(v) + ", out of range [0, " +
                     std::to_string(n_points) + ")");
    }
  }
  for (size_t c = 0; c + 1 < offsets.size(); ++c) {
    const int64_t begin = offsets[c], end = offsets[c + 1];
    if (end < begin) fail(path, "cell offsets decrease at cell " + std::to_string(c));
    const int64_t cell = first_cell + static_cast<int64_t>(c);
    if (!strips) {
      if (end - begin < 3) {
        fail(path, "polygon " + std::to_string(c) + " has fewer than 3 points");
      }
      soup.faces.emplace_back(connectivity.begin() + begin, connectivity.begin() + end);
      face_cell.push_back(cell);
      continue;
    }
    for (int64_t k = begin; k + 2 < end; ++k) {
      const auto a = static_cast<int32_t>(connectivity[k]);
      const auto b = static_cast<int32_t>(connectivity[k + 1]);
      const auto d = static_cast<int32_t>(connectivity[k + 2]);
      if ((k - begin) % 2 == 0)
        soup.faces.push_back({a, b, d});
      else
        soup.faces.push_back({b, a, d});
      face_cell.push_back(cell);
    }
  }
}

namespace {

bool is_integer_type(std::string_view t) {
  return t == "bit" || t == "char" || t == "unsigned_char" || t == "short" ||
         t == "unsigned_short" || t == "int" || t == "unsigned_int" || t == "long" ||
         t == "unsigned_long" || t == "vtkIdType" || t.starts_with("vtktypeint") ||
         t.starts_with("vtktypeuint");
}

class LegacyReader {
 public:
  LegacyReader(std::string_view data, size_t pos, const std::filesystem::path& path)
      : t_(data, pos), data_(data), path_(path) {}

  PolygonSoup read() {
    enum class Attributes { kNone, kPoint, kCell } attributes = Attributes::kNone;
    int64_t attribute_count = 0;
    int64_t cells_total = 0;
    std::vector<std::pair<std::string, std::vector<int64_t>>> cell_ints;
    for (std::string_view key = t_.next(); !key.empty(); key = t_.next()) {
      if (key == "DATASET") {
        const std::string_view type = t_.next();
        if (type != "POLYDATA") fail(path_, "dataset is " + std::string(type) + ", not POLYDATA");
      } else if (key == "POINTS") {
        const int64_t n = count("POINTS");
        const std::string_view type = t_.next();
        if (type.empty()) fail(path_, "POINTS without a type");
        check_values(n, 3, "POINTS");
        soup_.points.resize(static_cast<size_t>(n));
        for (auto& p : soup_.points) {
          for (int k = 0; k < 3; ++k) p[k] = number("point coordinate");
        }
      } else if (key == "VERTICES" || key == "LINES" || key == "POLYGONS" ||
                 key == "TRIANGLE_STRIPS") {
        const bool polys = key == "POLYGONS", strips = key == "TRIANGLE_STRIPS";
        std::vector<int64_t> offsets, connectivity;
        read_cells(std::string(key), offsets, connectivity);
        const auto n = static_cast<int64_t>(offsets.size()) - 1;
        // Cell data runs over verts, lines, polys and strips in file order.
        if (polys || strips) {
          append_vtk_cells(offsets, connectivity, strips, cells_total, soup_, face_cell_, path_);
        }
        cells_total += n;
      } else if (key == "POINT_DATA" || key == "CELL_DATA") {
        attributes = key == "POINT_DATA" ? Attributes::kPoint : Attributes::kCell;
        attribute_count = count(std::string(key));
      } else if (key == "SCALARS" || key == "GLOBAL_IDS" || key == "PEDIGREE_IDS") {
        if (attributes == Attributes::kNone) fail(path_, std::string(key) + " outside *_DATA");
        const std::string name(t_.next());
        const std::string type(t_.next());
        int64_t components = 1;
        if (key == "SCALARS") {
          // Optional component count, then an optional LOOKUP_TABLE line.
          Tokens rest(t_.line());
          std::string_view tok = rest.next();
          if (!tok.empty() && !parse_int(tok, components)) fail(path_, "bad SCALARS line");
          const size_t save = t_.pos();
          if (t_.next() != "LOOKUP_TABLE")
            t_ = Tokens(data_, save);
          else
            t_.next();
        }
        auto values = read_values(attribute_count, components, "SCALARS " + name);
        if (attributes == Attributes::kCell && components == 1 && is_integer_type(type)) {
          cell_ints.emplace_back(name, std::move(values));
        }
      } else if (key == "FIELD") {
        if (attributes == Attributes::kNone) fail(path_, "FIELD outside *_DATA");
        t_.next();
        const int64_t arrays = count("FIELD");
        for (int64_t a = 0; a < arrays; ++a) {
          const std::string name(t_.next());
          const int64_t components = count("FIELD array " + name);
          const int64_t tuples = count("FIELD array " + name);
          const std::string type(t_.next());
          auto values = read_values(tuples, components, "FIELD array " + name);
          if (attributes == Attributes::kCell && components == 1 && tuples == attribute_count &&
              is_integer_type(type)) {
            cell_ints.emplace_back(name, std::move(values));
          }
        }
      } else if (key == "LOOKUP_TABLE") {
        t_.next();
        read_values(count("LOOKUP_TABLE"), 4, "LOOKUP_TABLE");
      } else if (key == "COLOR_SCALARS") {
        t_.next();
        read_values(attribute_count, count("COLOR_SCALARS"), "COLOR_SCALARS");
      } else if (key == "VECTORS" || key == "NORMALS" || key == "TENSORS") {
        t_.next();
        t_.next();
        read_values(attribute_count, key == "TENSORS" ? 9 : 3, std::string(key));
      } else if (key == "TEXTURE_COORDINATES") {
        t_.next();
        const int64_t dim = count("TEXTURE_COORDINATES");
        t_.next();
        read_values(attribute_count, dim, "TEXTURE_COORDINATES");
      } else if (key == "METADATA") {
        skip_metadata();
      } else {
        fail(path_, "line " + std::to_string(t_.line_number()) + ": unexpected '" +
                        std::string(key) + "'");
      }
    }
    for (auto& [name, values] : cell_ints) {
      if (static_cast<int64_t>(values.size()) != cells_total) {
        fail(path_, "CELL_DATA array '" + name + "' has " + std::to_string(values.size()) +
                        " values for " + std::to_string(cells_total) + " cells");
      }
      auto& out = soup_.face_ints[name];
      out.reserve(soup_.faces.size());
      for (const int64_t c : face_cell_) out.push_back(static_cast<int32_t>(values[c]));
    }
    return std::move(soup_);
  }

 private:
  int64_t count(const std::string& what) {
    int64_t n = 0;
    if (!parse_int(t_.next(), n) || n < 0) {
      fail(path_, "line " + std::to_string(t_.line_number()) + ": bad count after " + what);
    }
    return n;
  }
  double number(const char* what) {
    const std::string_view tok = t_.next();
    double v = 0;
    if (tok.empty()) fail(path_, std::string("truncated: file ends inside ") + what + "s");
    if (!parse_double(tok, v)) {
      fail(path_, "line " + std::to_string(t_.line_number()) + ": bad " + what + " '" +
                      std::string(tok) + "'");
    }
    return v;
  }
  int64_t integer(const char* what) {
    const double v = number(what);
    if (v != static_cast<double>(static_cast<int64_t>(v))) {
      fail(path_, "line " + std::to_string(t_.line_number()) + ": " + what + " is not an integer");
    }
    return static_cast<int64_t>(v);
  }
  // Refuses counts that the rest of the file cannot hold ("0 " per value) before allocating.
  void check_values(int64_t n, int64_t components, const std::string& what) {
    if (components < 0 ||
        (components > 0 && n > 0 &&
         static_cast<uint64_t>(n) > (t_.remaining() + 1) / 2 / static_cast<uint64_t>(components))) {
      fail(path_, what + " claims " + std::to_string(n) + "x" + std::to_string(components) +
                      " values, more than the " + std::to_string(t_.remaining()) +
                      " bytes left can hold");
    }
  }
  std::vector<int64_t> read_values(int64_t n, int64_t components, const std::string& what) {
    check_values(n, components, what);
    std::vector<int64_t> values;
    const bool keep = components == 1;
    if (keep) values.reserve(static_cast<size_t>(n));
    for (int64_t i = 0; i < n * components; ++i) {
      const double v = number("attribute value");
      if (keep) values.push_back(static_cast<int64_t>(v));
    }
    return values;
  }
  void read_cells(const std::string& key, std::vector<int64_t>& offsets,
                  std::vector<int64_t>& connectivity) {
    const int64_t a = count(key), b = count(key);
    const size_t save = t_.pos();
    if (t_.next() == "OFFSETS") {  // VTK 5.x: a = offsets (cells + 1), b = connectivity size
      t_.next();
      check_values(a + b, 1, key);
      for (int64_t i = 0; i < a; ++i) offsets.push_back(integer("offset"));
      if (t_.next() != "CONNECTIVITY") fail(path_, key + ": OFFSETS without CONNECTIVITY");
      t_.next();
      for (int64_t i = 0; i < b; ++i) connectivity.push_back(integer("point index"));
      if (offsets.empty()) offsets.push_back(0);
      return;
    }
    t_ = Tokens(data_, save);
    check_values(b, 1, key);  // a cells in b integers ("k i1 … ik" each)
    if (a > b)
      fail(path_, key + ": " + std::to_string(a) + " cells cannot fit in " + std::to_string(b) +
                      " integers");
    offsets.reserve(static_cast<size_t>(a) + 1);
    offsets.push_back(0);
    connectivity.reserve(static_cast<size_t>(b - a));
    int64_t used = 0;
    for (int64_t c = 0; c < a; ++c) {
      const int64_t k = integer("cell size");
      used += 1 + k;
      if (k < 0 || used > b)
        fail(path_, key + ": cell sizes exceed the declared " + std::to_string(b));
      for (int64_t i = 0; i < k; ++i) connectivity.push_back(integer("point index"));
      offsets.push_back(static_cast<int64_t>(connectivity.size()));
    }
    if (used != b)
      fail(path_, key + ": cells use " + std::to_string(used) + " integers, header says " +
                      std::to_string(b));
  }
  // METADATA blocks end at the first empty line.
  void skip_metadata() {
    t_.line();
    while (t_.remaining() > 0) {
      const std::string_view l = t_.line();
      if (Tokens(l).at_end()) return;
    }
  }

  Tokens t_;
  std::string_view data_;
  const std::filesystem::path& path_;
  PolygonSoup soup_;
  std::vector<int64_t> face_cell_;
};

}  // namespace

PolygonSoup read_vtk(std::string_view data, const std::filesystem::path& path) {
  Tokens lines(data);
  if (!lines.line().starts_with("# vtk DataFile")) fail(path, "no '# vtk DataFile' header line");
  lines.line();  // title
  Tokens format(lines.line());
  const std::string_view encoding = format.next();
  if (encoding == "BINARY") fail(path, "binary legacy VTK is not supported (use ASCII or .vtp)");
  if (encoding != "ASCII") fail(path, "third line must be ASCII or BINARY");
  return LegacyReader(data, lines.pos(), path).read();
}

std::string write_vtk(const PolygonSoup& soup) {
  std::string out = "# vtk DataFile Version 3.0\nangiomesh\nASCII\nDATASET POLYDATA\nPOINTS ";
  append_number(out, static_cast<int64_t>(soup.points.size()));
  out += " double\n";
  for (const auto& p : soup.points) {
    for (int k = 0; k < 3; ++k) {
      append_number(out, p[k]);
      out += k < 2 ? ' ' : '\n';
    }
  }
  int64_t size = 0;
  for (const auto& f : soup.faces) size += 1 + static_cast<int64_t>(f.size());
  out += "POLYGONS ";
  append_number(out, static_cast<int64_t>(soup.faces.size()));
  out += ' ';
  append_number(out, size);
  out += '\n';
  append_face_lines(out, soup);
  if (!soup.face_ints.empty()) {
    out += "CELL_DATA " + std::to_string(soup.faces.size()) + "\n";
    for (const auto& [name, values] : soup.face_ints) {
      if (name.empty() || std::any_of(name.begin(), name.end(), Tokens::is_space)) {
        throw InvalidInput("mesh", "VTK: face property name '" + name + "' is empty or has spaces");
      }
      out += "SCALARS " + name + " int 1\nLOOKUP_TABLE default\n";
      for (const int32_t v : values) {
        append_number(out, int64_t{v});
        out += '\n';
      }
    }
  }
  return out;
}

}  // namespace angiomesh::mesh::detail
