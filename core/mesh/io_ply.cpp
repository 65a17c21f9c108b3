// PLY (Turk 1994): ASCII, binary little- and big-endian. The "vertex" element gives x, y, z; the
// "face" element gives vertex_indices (or vertex_index) and, for every other integer scalar
// property, one face_ints entry of that name. Other elements and properties are skipped.
#include "angiomesh/mesh/io_internal.h"
#include "angiomesh/util/error.h"

#include <algorithm>
#include <bit>
#include <cmath>
#include <optional>

namespace angiomesh::mesh::detail {
namespace {

enum class Type { kInt8, kUInt8, kInt16, kUInt16, kInt32, kUInt32, kFloat32, kFloat64 };

size_t size_of(Type t) {
  switch (t) {
    case Type::kInt8:
    case Type::kUInt8:
      return 1;
    case Type::kInt16:
    case Type::kUInt16:
      return 2;
    case Type::kInt32:
    case Type::kUInt32:
    case Type::kFloat32:
      return 4;
    case Type::kFloat64:
      return 8;
  }
  return 1;
}

bool is_integer(Type t) {
  return t != Type::kFloat32 && t != Type::kFloat64;
}

std::optional<Type> type_named(std::string_view name) {
  if (name == "char" || name == "int8") return Type::kInt8;
  if (name == "uchar" || name == "uint8") return Type::kUInt8;
  if (name == "short" || name == "int16") return Type::kInt16;
  if (name == "ushort" || name == "uint16") return Type::kUInt16;
  if (name == "int" || name == "int32") return Type::kInt32;
  if (name == "uint" || name == "uint32") return Type::kUInt32;
  if (name == "float" || name == "float32") return Type::kFloat32;
  if (name == "double" || name == "float64") return Type::kFloat64;
  return std::nullopt;
}

struct Property {
  std::string name;
  Type type = Type::kFloat32;  // the item type for lists
  bool list = false;
  Type count_type = Type::kUInt8;
};

struct Element {
  std::string name;
  int64_t count = 0;
  std::vector<Property> properties;
};

enum class Encoding { kAscii, kLittle, kBig };

// Reads one scalar of a PLY type, from text tokens or binary bytes.
class ValueReader {
 public:
  ValueReader(std::string_view data, size_t pos, Encoding encoding,
              const std::filesystem::path& path)
      : data_(data), pos_(pos), encoding_(encoding), tokens_(data, pos), path_(path) {}

  double read(Type type) {
    if (encoding_ == Encoding::kAscii) {
      const std::string_view tok = tokens_.next();
      double v = 0;
      if (tok.empty()) fail(path_, "truncated: data ends before the element counts are read");
      if (!parse_double(tok, v)) {
        fail(path_, "line " + std::to_string(tokens_.line_number()) + ": bad number '" +
                        std::string(tok) + "'");
      }
      return v;
    }
    const size_t n = size_of(type);
    if (pos_ + n > data_.size()) {
      fail(path_, "truncated: binary data ends at byte " + std::to_string(data_.size()) +
                      " before the element counts are read");
    }
    unsigned char bytes[8];
    std::memcpy(bytes, data_.data() + pos_, n);
    pos_ += n;
    const bool swap = (encoding_ == Encoding::kBig) == (std::endian::native == std::endian::little);
    if (swap) std::reverse(bytes, bytes + n);
    switch (type) {
      case Type::kInt8:
        return static_cast<int8_t>(bytes[0]);
      case Type::kUInt8:
        return bytes[0];
      case Type::kInt16:
        return load<int16_t>(bytes);
      case Type::kUInt16:
        return load<uint16_t>(bytes);
      case Type::kInt32:
        return load<int32_t>(bytes);
      case Type::kUInt32:
        return load<uint32_t>(bytes);
      case Type::kFloat32:
        return load<float>(bytes);
      case Type::kFloat64:
        return load<double>(bytes);
    }
    return 0;
  }

  // Bytes (binary) or characters (ASCII) left.
  size_t remaining() const {
    return encoding_ == Encoding::kAscii ? tokens_.remaining() : data_.size() - pos_;
  }

 private:
  template <typename T>
  static double load(const unsigned char* bytes) {
    T v;
    std::memcpy(&v, bytes, sizeof v);
    return static_cast<double>(v);
  }
  std::string_view data_;
  size_t pos_;
  Encoding encoding_;
  Tokens tokens_;
  const std::filesystem::path& path_;
};

}  // namespace

PolygonSoup read_ply(std::string_view data, const std::filesystem::path& path) {
  Tokens header(data);
  if (header.line() != "ply") fail(path, "does not start with 'ply'");
  Encoding encoding = Encoding::kAscii;
  bool have_format = false;
  std::vector<Element> elements;
  for (;;) {
    if (header.remaining() == 0) fail(path, "header has no end_header");
    Tokens t(header.line());
    const std::string_view key = t.next();
    if (key == "end_header") break;
    if (key.empty() || key == "comment" || key == "obj_info") continue;
    if (key == "format") {
      const std::string_view f = t.next();
      if (f == "ascii")
        encoding = Encoding::kAscii;
      else if (f == "binary_little_endian")
        encoding = Encoding::kLittle;
      else if (f == "binary_big_endian")
        encoding = Encoding::kBig;
      else
        fail(path, "unknown PLY format '" + std::string(f) + "'");
      have_format = true;
    } else if (key == "element") {
      Element e;
      e.name = t.next();
      if (e.name.empty() || !parse_int(t.next(), e.count) || e.count < 0) {
        fail(path, "bad element line for '" + e.name + "'");
      }
      elements.push_back(std::move(e));
    } else if (key == "property") {
      if (elements.empty()) fail(path, "property before any element");
      Property p;
      std::string_view type = t.next();
      if (type == "list") {
        p.list = true;
        const auto count_type = type_named(t.next());
        if (!count_type || !is_integer(*count_type)) fail(path, "bad list count type");
        p.count_type = *count_type;
        type = t.next();
      }
      const auto item_type = type_named(type);
      if (!item_type) fail(path, "unknown property type '" + std::string(type) + "'");
      p.type = *item_type;
      p.name = t.next();
      if (p.name.empty()) fail(path, "property without a name");
      elements.back().properties.push_back(std::move(p));
    } else {
      fail(path, "unknown header line starting with '" + std::string(key) + "'");
    }
  }
  if (!have_format) fail(path, "header has no format line");

  ValueReader in(data, header.pos(), encoding, path);
  PolygonSoup soup;
  bool have_vertices = false;
  for (const Element& e : elements) {
    // A record takes at least this many bytes (binary) or characters (ASCII, "0 " per value), so
    // a count the remaining data cannot hold is refused before anything is allocated.
    size_t min_record = 0;
    for (const Property& p : e.properties) {
      min_record += encoding == Encoding::kAscii ? 2 : size_of(p.list ? p.count_type : p.type);
    }
    if (e.count > 0 && min_record == 0) fail(path, "element '" + e.name + "' has no properties");
    if (e.count > 0 &&
        static_cast<uint64_t>(e.count) > (in.remaining() + 1) / std::max<size_t>(min_record, 1)) {
      fail(path, "truncated or corrupt: header claims " + std::to_string(e.count) + " '" + e.name +
                     "' elements, the " + std::to_string(in.remaining()) +
                     " bytes left can hold at most " +
                     std::to_string((in.remaining() + 1) / min_record));
    }
    const bool is_vertex = e.name == "vertex";
    const bool is_face = e.name == "face";
    if (is_vertex && e.count > INT32_MAX) fail(path, "too many vertices");
    int axis[3] = {-1, -1, -1};
    int indices = -1;
    std::vector<std::pair<int, std::vector<int32_t>*>> ints;
    for (size_t k = 0; k < e.properties.size(); ++k) {
      const Property& p = e.properties[k];
      if (is_vertex && !p.list && (p.name == "x" || p.name == "y" || p.name == "z")) {
        axis[p.name[0] - 'x'] = static_cast<int>(k);
      }
      if (is_face && p.list && (p.name == "vertex_indices" || p.name == "vertex_index")) {
        indices = static_cast<int>(k);
      }
    }
    if (is_vertex) {
      if (axis[0] < 0 || axis[1] < 0 || axis[2] < 0) fail(path, "vertex element lacks x, y or z");
      if (have_vertices) fail(path, "two vertex elements");
      have_vertices = true;
      soup.points.resize(static_cast<size_t>(e.count));
    }
    if (is_face) {
      if (indices < 0) fail(path, "face element lacks a vertex_indices list");
      if (!soup.faces.empty()) fail(path, "two face elements");
      soup.faces.resize(static_cast<size_t>(e.count));
      for (size_t k = 0; k < e.properties.size(); ++k) {
        const Property& p = e.properties[k];
        if (!p.list && is_integer(p.type)) {
          auto& values = soup.face_ints[p.name];
          values.resize(static_cast<size_t>(e.count));
          ints.emplace_back(static_cast<int>(k), &values);
        }
      }
    }
    std::vector<double> scalars(e.properties.size());
    for (int64_t i = 0; i < e.count; ++i) {
      for (size_t k = 0; k < e.properties.size(); ++k) {
        const Property& p = e.properties[k];
        if (!p.list) {
          scalars[k] = in.read(p.type);
          continue;
        }
        const double n = in.read(p.count_type);
        const size_t item = encoding == Encoding::kAscii ? 2 : size_of(p.type);
        if (n < 0 || n > static_cast<double>(in.remaining() / item + 1)) {
          fail(path, "truncated or corrupt: " + e.name + " " + std::to_string(i) +
                         " has a list of " + std::to_string(static_cast<int64_t>(n)) +
                         " items, longer than the " + std::to_string(in.remaining()) +
                         " bytes left");
        }
        const auto count = static_cast<size_t>(n);
        if (is_face && static_cast<int>(k) == indices) {
          auto& face = soup.faces[static_cast<size_t>(i)];
          face.resize(count);
          for (auto& v : face) {
            const double index = in.read(p.type);
            if (!(index >= 0 && index < static_cast<double>(soup.points.size()))) {
              fail(path, "face " + std::to_string(i) + " refers to vertex " +
                             std::to_string(static_cast<int64_t>(index)) + ", out of range [0, " +
                             std::to_string(soup.points.size()) + ")");
            }
            v = static_cast<int32_t>(index);
          }
        } else {
          for (size_t j = 0; j < count; ++j) in.read(p.type);
        }
      }
      if (is_vertex) {
        soup.points[static_cast<size_t>(i)] =
            Eigen::Vector3d(scalars[axis[0]], scalars[axis[1]], scalars[axis[2]]);
      }
      for (auto& [k, values] : ints) {
        const double v = scalars[k];
        if (v < INT32_MIN || v > INT32_MAX) {
          fail(path, "face property '" + e.properties[k].name + "' out of int32 range");
        }
        (*values)[static_cast<size_t>(i)] = static_cast<int32_t>(v);
      }
    }
  }
  if (!have_vertices) fail(path, "no vertex element");
  return soup;
}

std::string write_ply(const PolygonSoup& soup) {
  size_t max_size = 0;
  for (const auto& f : soup.faces) max_size = std::max(max_size, f.size());
  const bool small = max_size <= 255;
  std::string out = "ply\nformat binary_little_endian 1.0\ncomment written by angiomesh\n";
  out += "element vertex " + std::to_string(soup.points.size()) + "\n";
  out += "property double x\nproperty double y\nproperty double z\n";
  out += "element face " + std::to_string(soup.faces.size()) + "\n";
  out +=
      small ? "property list uchar int vertex_indices\n" : "property list int int vertex_indices\n";
  for (const auto& [name, values] : soup.face_ints) {
    if (name.empty() || std::any_of(name.begin(), name.end(), Tokens::is_space)) {
      throw InvalidInput("mesh", "PLY: face property name '" + name + "' is empty or has spaces");
    }
    out += "property int " + name + "\n";
  }
  out += "end_header\n";
  out.reserve(out.size() + soup.points.size() * 24 + soup.faces.size() * (1 + 4 * max_size));
  static_assert(std::endian::native == std::endian::little, "PLY writer assumes little endian");
  for (const auto& p : soup.points) {
    for (int k = 0; k < 3; ++k) append_binary(out, p[k]);
  }
  for (size_t f = 0; f < soup.faces.size(); ++f) {
    const auto& face = soup.faces[f];
    if (small)
      append_binary(out, static_cast<uint8_t>(face.size()));
    else
      append_binary(out, static_cast<int32_t>(face.size()));
    for (const int32_t v : face) append_binary(out, v);
    for (const auto& [name, values] : soup.face_ints) append_binary(out, values[f]);
  }
  return out;
}

}  // namespace angiomesh::mesh::detail
