// VTK XML PolyData (.vtp): DataArrays in ascii, inline base64 ("binary") and appended (base64 or
// raw) formats, uncompressed or compressed by vtkZLibDataCompressor, UInt32 or UInt64 headers,
// either byte order, several Pieces. Polys and Strips become faces (Verts and Lines are ignored);
// single-component integer CellData arrays become face_ints. Written as ASCII.
//
// Binary layout (VTK's vtkXMLWriter): uncompressed = [byte count][bytes]; compressed =
// [#blocks][block size][last block size][compressed size × #blocks][zlib blocks]. Inline, the
// header and the data are base64-encoded separately; decoding base64 quartet by quartet reads both
// layouts the same way.
#include "angiomesh/mesh/io_internal.h"
#include "angiomesh/util/error.h"

#include <zlib.h>

#include <algorithm>
#include <bit>
#include <map>
#include <optional>

namespace angiomesh::mesh::detail {
namespace {

struct Tag {
  std::string name;
  std::map<std::string, std::string, std::less<>> attributes;
  bool closing = false;
  bool self_closing = false;
  size_t end = 0;  // position just after '>'

  std::string attribute(std::string_view key, std::string fallback = {}) const {
    const auto it = attributes.find(key);
    return it == attributes.end() ? fallback : it->second;
  }
};

// The next tag at or after pos (comments, declarations and processing instructions skipped), or
// nullopt at the end of the document.
std::optional<Tag> next_tag(std::string_view xml, size_t& pos, const std::filesystem::path& path) {
  for (;;) {
    const size_t lt = xml.find('<', pos);
    if (lt == std::string_view::npos) return std::nullopt;
    if (xml.substr(lt, 4) == "<!--") {
      const size_t e = xml.find("-->", lt);
      if (e == std::string_view::npos) fail(path, "unterminated XML comment");
      pos = e + 3;
      continue;
    }
    if (xml.substr(lt, 2) == "<?" || xml.substr(lt, 2) == "<!") {
      const size_t e = xml.find('>', lt);
      if (e == std::string_view::npos) fail(path, "unterminated XML declaration");
      pos = e + 1;
      continue;
    }
    Tag tag;
    size_t i = lt + 1;
    if (i < xml.size() && xml[i] == '/') {
      tag.closing = true;
      ++i;
    }
    const auto is_name = [](char c) {
      return std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == ':' || c == '-' ||
             c == '.';
    };
    size_t s = i;
    while (i < xml.size() && is_name(xml[i])) ++i;
    tag.name = xml.substr(s, i - s);
    if (tag.name.empty()) fail(path, "malformed XML tag at byte " + std::to_string(lt));
    for (;;) {
      while (i < xml.size() && Tokens::is_space(xml[i])) ++i;
      if (i >= xml.size()) fail(path, "unterminated XML tag <" + tag.name + ">");
      if (xml[i] == '>') {
        ++i;
        break;
      }
      if (xml[i] == '/' && i + 1 < xml.size() && xml[i + 1] == '>') {
        tag.self_closing = true;
        i += 2;
        break;
      }
      s = i;
      while (i < xml.size() && is_name(xml[i])) ++i;
      const std::string key(xml.substr(s, i - s));
      while (i < xml.size() && Tokens::is_space(xml[i])) ++i;
      if (key.empty() || i + 1 >= xml.size() || xml[i] != '=') {
        fail(path, "malformed attribute in <" + tag.name + "> at byte " + std::to_string(i));
      }
      ++i;
      while (i < xml.size() && Tokens::is_space(xml[i])) ++i;
      const char quote = i < xml.size() ? xml[i] : '\0';
      if (quote != '"' && quote != '\'') fail(path, "unquoted attribute '" + key + "'");
      const size_t e = xml.find(quote, i + 1);
      if (e == std::string_view::npos) fail(path, "unterminated attribute '" + key + "'");
      tag.attributes[key] = std::string(xml.substr(i + 1, e - i - 1));
      i = e + 1;
    }
    tag.end = i;
    pos = i;
    return tag;
  }
}

std::string base64_decode(std::string_view text, const std::filesystem::path& path) {
  static const auto table = [] {
    std::array<int8_t, 256> t{};
    t.fill(-1);
    const char* alphabet = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    for (int i = 0; i < 64; ++i)
      t[static_cast<unsigned char>(alphabet[i])] = static_cast<int8_t>(i);
    return t;
  }();
  std::string out;
  out.reserve(text.size() / 4 * 3);
  int quartet[4];
  int n = 0, pad = 0;
  for (const char c : text) {
    if (Tokens::is_space(c)) continue;
    if (c == '=') {
      quartet[n++] = 0;
      ++pad;
    } else {
      const int v = table[static_cast<unsigned char>(c)];
      if (v < 0 || pad > 0) fail(path, "invalid base64 data");
      quartet[n++] = v;
    }
    if (n == 4) {
      const uint32_t bits = (uint32_t(quartet[0]) << 18) | (uint32_t(quartet[1]) << 12) |
                            (uint32_t(quartet[2]) << 6) | uint32_t(quartet[3]);
      out += static_cast<char>(bits >> 16);
      if (pad < 2) out += static_cast<char>((bits >> 8) & 0xff);
      if (pad < 1) out += static_cast<char>(bits & 0xff);
      if (pad > 2) fail(path, "invalid base64 padding");
      n = 0;
      pad = 0;
    }
  }
  if (n != 0) fail(path, "truncated base64 data");
  return out;
}

enum class Scalar { kInt8, kUInt8, kInt16, kUInt16, kInt32, kUInt32, kInt64, kUInt64, kF32, kF64 };

std::optional<Scalar> scalar_named(std::string_view t) {
  if (t == "Int8" || t == "Char") return Scalar::kInt8;
  if (t == "UInt8") return Scalar::kUInt8;
  if (t == "Int16") return Scalar::kInt16;
  if (t == "UInt16") return Scalar::kUInt16;
  if (t == "Int32") return Scalar::kInt32;
  if (t == "UInt32") return Scalar::kUInt32;
  if (t == "Int64") return Scalar::kInt64;
  if (t == "UInt64") return Scalar::kUInt64;
  if (t == "Float32") return Scalar::kF32;
  if (t == "Float64") return Scalar::kF64;
  return std::nullopt;
}

size_t size_of(Scalar s) {
  switch (s) {
    case Scalar::kInt8:
    case Scalar::kUInt8:
      return 1;
    case Scalar::kInt16:
    case Scalar::kUInt16:
      return 2;
    case Scalar::kInt32:
    case Scalar::kUInt32:
    case Scalar::kF32:
      return 4;
    default:
      return 8;
  }
}

struct ArrayRef {
  std::string section;  // PointData, CellData, Points, Polys, Strips, …
  std::string name;
  Scalar type = Scalar::kF32;
  int64_t components = 1;
  std::string format;  // ascii, binary, appended
  int64_t offset = 0;
  std::string text_storage;  // inline content (ascii, binary), child elements removed
};

struct PieceRefs {
  int64_t points = 0, verts = 0, lines = 0, polys = 0, strips = 0;
  std::vector<ArrayRef> arrays;
};

class VtpReader {
 public:
  VtpReader(std::string_view data, const std::filesystem::path& path) : xml_(data), path_(path) {}

  PolygonSoup read() {
    scan();
    PolygonSoup soup;
    for (const PieceRefs& piece : pieces_) add_piece(piece, soup);
    return soup;
  }

 private:
  void scan() {
    size_t pos = 0;
    bool have_file = false;
    std::vector<std::string> stack;
    while (auto tag = next_tag(xml_, pos, path_)) {
      if (tag->closing) {
        if (stack.empty() || stack.back() != tag->name) {
          fail(path_, "XML: unexpected </" + tag->name + ">");
        }
        stack.pop_back();
        continue;
      }
      if (tag->name == "VTKFile") {
        have_file = true;
        if (tag->attribute("type") != "PolyData") {
          fail(path_, "VTKFile type is '" + tag->attribute("type") + "', not PolyData");
        }
        big_endian_ = tag->attribute("byte_order", "LittleEndian") == "BigEndian";
        const std::string header = tag->attribute("header_type", "UInt32");
        if (header != "UInt32" && header != "UInt64") fail(path_, "bad header_type " + header);
        header_size_ = header == "UInt64" ? 8 : 4;
        const std::string compressor = tag->attribute("compressor");
        if (!compressor.empty() && compressor != "vtkZLibDataCompressor") {
          fail(path_,
               "compressor " + compressor + " is not supported (only vtkZLibDataCompressor)");
        }
        compressed_ = !compressor.empty();
      } else if (tag->name == "Piece") {
        PieceRefs piece;
        piece.points = count_attribute(*tag, "NumberOfPoints");
        piece.verts = count_attribute(*tag, "NumberOfVerts");
        piece.lines = count_attribute(*tag, "NumberOfLines");
        piece.polys = count_attribute(*tag, "NumberOfPolys");
        piece.strips = count_attribute(*tag, "NumberOfStrips");
        pieces_.push_back(std::move(piece));
      } else if (tag->name == "DataArray") {
        if (pieces_.empty() || stack.empty()) fail(path_, "DataArray outside a Piece");
        pieces_.back().arrays.push_back(array_ref(*tag, stack.back(), pos));
        continue;  // array_ref moved pos past </DataArray>
      } else if (tag->name == "AppendedData") {
        const std::string encoding = tag->attribute("encoding", "raw");
        if (encoding != "raw" && encoding != "base64") fail(path_, "bad AppendedData encoding");
        raw_ = encoding == "raw";
        const size_t underscore = xml_.find('_', tag->end);
        if (underscore == std::string_view::npos) fail(path_, "AppendedData without '_' marker");
        size_t end = xml_.rfind("</AppendedData>");
        if (end == std::string_view::npos || end < underscore) end = xml_.size();
        appended_ = xml_.substr(underscore + 1, end - underscore - 1);
        break;  // raw data may hold any byte: nothing after it is parsed
      }
      if (!tag->self_closing) stack.push_back(tag->name);
    }
    if (!have_file) fail(path_, "not a VTK XML file (no <VTKFile>)");
    if (pieces_.empty()) fail(path_, "no <Piece> in PolyData");
  }

  int64_t count_attribute(const Tag& tag, std::string_view key) {
    const std::string value = tag.attribute(key, "0");
    int64_t n = 0;
    if (!parse_int(value, n) || n < 0) {
      fail(path_, "bad " + std::string(key) + "=\"" + value + "\"");
    }
    return n;
  }

  ArrayRef array_ref(const Tag& tag, const std::string& section, size_t& pos) {
    ArrayRef a;
    a.section = section;
    a.name = tag.attribute("Name");
    const auto type = scalar_named(tag.attribute("type"));
    if (!type)
      fail(path_, "DataArray '" + a.name + "' has unknown type '" + tag.attribute("type") + "'");
    a.type = *type;
    a.components = count_attribute(tag, "NumberOfComponents");
    if (tag.attributes.find("NumberOfComponents") == tag.attributes.end()) a.components = 1;
    if (a.components < 1) fail(path_, "DataArray '" + a.name + "' has no components");
    a.format = tag.attribute("format", "ascii");
    if (a.format != "ascii" && a.format != "binary" && a.format != "appended") {
      fail(path_, "DataArray '" + a.name + "' has unknown format '" + a.format + "'");
    }
    if (a.format == "appended") a.offset = count_attribute(tag, "offset");
    if (tag.self_closing) return a;
    // Content up to the matching </DataArray>, with child elements (InformationKey) left out.
    int depth = 0;
    size_t text_start = tag.end;
    pos = tag.end;
    for (;;) {
      const size_t before = xml_.find('<', pos);
      auto child = next_tag(xml_, pos, path_);
      if (!child) fail(path_, "DataArray '" + a.name + "' is not closed");
      if (depth == 0 && before != std::string_view::npos) {
        a.text_storage.append(xml_.substr(text_start, before - text_start));
      }
      if (child->closing) {
        if (depth == 0) {
          if (child->name != "DataArray") fail(path_, "XML: unexpected </" + child->name + ">");
          break;
        }
        --depth;
      } else if (!child->self_closing) {
        ++depth;
      }
      text_start = pos;
    }
    return a;
  }

  // Raw bytes of a binary or appended array (header included).
  std::string binary_bytes(const ArrayRef& a) {
    if (a.format == "binary") return base64_decode(a.text_storage, path_);
    if (a.offset > static_cast<int64_t>(appended_.size())) {
      fail(path_, "DataArray '" + a.name + "' offset " + std::to_string(a.offset) +
                      " is past the appended data");
    }
    if (raw_) return std::string(appended_.substr(static_cast<size_t>(a.offset)));
    // base64: the array's text runs to the next array's offset.
    size_t end = appended_.size();
    for (const PieceRefs& p : pieces_) {
      for (const ArrayRef& other : p.arrays) {
        if (other.format == "appended" && other.offset > a.offset) {
          end = std::min(end, static_cast<size_t>(other.offset));
        }
      }
    }
    std::string_view text = appended_.substr(static_cast<size_t>(a.offset), end - a.offset);
    while (!text.empty() && Tokens::is_space(text.back())) text.remove_suffix(1);
    return base64_decode(text, path_);
  }

  uint64_t header_word(std::string_view bytes, size_t index, const std::string& name) {
    if ((index + 1) * header_size_ > bytes.size()) {
      fail(path_, "DataArray '" + name + "': truncated binary header");
    }
    unsigned char b[8] = {};
    std::memcpy(b, bytes.data() + index * header_size_, header_size_);
    if (big_endian_) std::reverse(b, b + header_size_);
    if (header_size_ == 4) {
      uint32_t v;
      std::memcpy(&v, b, 4);
      return v;
    }
    uint64_t v;
    std::memcpy(&v, b, 8);
    return v;
  }

  // Uncompressed payload of a binary/appended array.
  std::string payload(const ArrayRef& a) {
    const std::string bytes = binary_bytes(a);
    const std::string_view view(bytes);
    if (!compressed_) {
      const uint64_t n = header_word(view, 0, a.name);
      if (n > view.size() - header_size_) {
        fail(path_, "DataArray '" + a.name + "': header claims " + std::to_string(n) +
                        " bytes, only " + std::to_string(view.size() - header_size_) + " present");
      }
      return std::string(view.substr(header_size_, n));
    }
    const uint64_t blocks = header_word(view, 0, a.name);
    const uint64_t block_size = header_word(view, 1, a.name);
    const uint64_t last_size = header_word(view, 2, a.name);
    if (blocks > view.size() / header_size_) {
      fail(path_,
           "DataArray '" + a.name + "': header claims " + std::to_string(blocks) + " blocks");
    }
    size_t data_pos = (3 + blocks) * header_size_;
    uint64_t compressed_total = 0;
    for (uint64_t b = 0; b < blocks; ++b) compressed_total += header_word(view, 3 + b, a.name);
    if (data_pos > view.size() || compressed_total > view.size() - data_pos) {
      fail(path_, "DataArray '" + a.name + "': compressed blocks are truncated");
    }
    const uint64_t total =
        blocks == 0 ? 0 : (blocks - 1) * block_size + (last_size == 0 ? block_size : last_size);
    // zlib cannot expand by more than ~1032:1, so larger claims are corrupt (and never allocated).
    if (last_size > block_size || total > 1032 * compressed_total + 1024) {
      fail(path_, "DataArray '" + a.name + "': block sizes are inconsistent with the data");
    }
    std::string out(total, '\0');
    size_t out_pos = 0;
    for (uint64_t b = 0; b < blocks; ++b) {
      const uint64_t csize = header_word(view, 3 + b, a.name);
      uLongf expected = b + 1 == blocks && last_size != 0 ? last_size : block_size;
      const uLongf want = expected;
      const int rc = uncompress(reinterpret_cast<Bytef*>(out.data() + out_pos), &expected,
                                reinterpret_cast<const Bytef*>(view.data() + data_pos), csize);
      if (rc != Z_OK || expected != want) {
        fail(path_, "DataArray '" + a.name + "': zlib block " + std::to_string(b) + " is corrupt");
      }
      out_pos += want;
      data_pos += csize;
    }
    return out;
  }

  template <typename T>
  static T load(const char* p, bool swap) {
    unsigned char b[sizeof(T)];
    std::memcpy(b, p, sizeof(T));
    if (swap) std::reverse(b, b + sizeof(T));
    T v;
    std::memcpy(&v, b, sizeof(T));
    return v;
  }

  // The array's values as doubles (Points) or integers (everything else); expected < 0: any count.
  template <typename Out>
  std::vector<Out> values(const ArrayRef& a, int64_t expected) {
    std::vector<Out> out;
    if (a.format == "ascii") {
      Tokens t(a.text_storage);
      if (expected >= 0 && static_cast<uint64_t>(expected) > (t.remaining() + 1) / 2) {
        fail(path_,
             "DataArray '" + a.name + "' is too short for " + std::to_string(expected) + " values");
      }
      if (expected >= 0) out.reserve(static_cast<size_t>(expected));
      for (std::string_view tok = t.next(); !tok.empty(); tok = t.next()) {
        double v = 0;
        if (!parse_double(tok, v))
          fail(path_, "DataArray '" + a.name + "': bad number '" + std::string(tok) + "'");
        out.push_back(static_cast<Out>(v));
      }
    } else {
      const std::string bytes = payload(a);
      const size_t item = size_of(a.type);
      if (bytes.size() % item != 0) fail(path_, "DataArray '" + a.name + "': partial value");
      const size_t n = bytes.size() / item;
      out.resize(n);
      const bool swap = big_endian_ == (std::endian::native == std::endian::little);
      const char* p = bytes.data();
      for (size_t i = 0; i < n; ++i, p += item) {
        switch (a.type) {
          case Scalar::kInt8:
            out[i] = static_cast<Out>(load<int8_t>(p, swap));
            break;
          case Scalar::kUInt8:
            out[i] = static_cast<Out>(load<uint8_t>(p, swap));
            break;
          case Scalar::kInt16:
            out[i] = static_cast<Out>(load<int16_t>(p, swap));
            break;
          case Scalar::kUInt16:
            out[i] = static_cast<Out>(load<uint16_t>(p, swap));
            break;
          case Scalar::kInt32:
            out[i] = static_cast<Out>(load<int32_t>(p, swap));
            break;
          case Scalar::kUInt32:
            out[i] = static_cast<Out>(load<uint32_t>(p, swap));
            break;
          case Scalar::kInt64:
            out[i] = static_cast<Out>(load<int64_t>(p, swap));
            break;
          case Scalar::kUInt64:
            out[i] = static_cast<Out>(load<uint64_t>(p, swap));
            break;
          case Scalar::kF32:
            out[i] = static_cast<Out>(load<float>(p, swap));
            break;
          case Scalar::kF64:
            out[i] = static_cast<Out>(load<double>(p, swap));
            break;
        }
      }
    }
    if (expected >= 0 && static_cast<int64_t>(out.size()) != expected) {
      fail(path_, "DataArray '" + a.name + "' has " + std::to_string(out.size()) +
                      " values, expected " + std::to_string(expected));
    }
    return out;
  }

  const ArrayRef* find(const PieceRefs& piece, std::string_view section, std::string_view name) {
    for (const ArrayRef& a : piece.arrays) {
      if (a.section == section && (name.empty() || a.name == name)) return &a;
    }
    return nullptr;
  }

  void add_cells(const PieceRefs& piece, std::string_view section, int64_t cells, bool strips,
                 int64_t first_cell, PolygonSoup& part, std::vector<int64_t>& face_cell) {
    if (cells == 0) return;
    const ArrayRef* conn = find(piece, section, "connectivity");
    const ArrayRef* offs = find(piece, section, "offsets");
    if (!conn || !offs) fail(path_, std::string(section) + " lacks connectivity or offsets");
    std::vector<int64_t> offsets = values<int64_t>(*offs, cells);
    offsets.insert(offsets.begin(), 0);
    const std::vector<int64_t> connectivity = values<int64_t>(*conn, -1);
    append_vtk_cells(offsets, connectivity, strips, first_cell, part, face_cell, path_);
  }

  void add_piece(const PieceRefs& piece, PolygonSoup& soup) {
    PolygonSoup part;
    if (piece.points > INT32_MAX) fail(path_, "too many points");
    if (piece.points > 0) {
      const ArrayRef* pts = find(piece, "Points", "");
      if (!pts) fail(path_, "Piece without Points");
      if (pts->components != 3) fail(path_, "Points must have 3 components");
      const auto xyz = values<double>(*pts, piece.points * 3);
      part.points.resize(static_cast<size_t>(piece.points));
      for (size_t i = 0; i < part.points.size(); ++i) {
        part.points[i] = Eigen::Vector3d(xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2]);
      }
    }
    std::vector<int64_t> face_cell;
    const int64_t first_poly = piece.verts + piece.lines;
    add_cells(piece, "Polys", piece.polys, false, first_poly, part, face_cell);
    add_cells(piece, "Strips", piece.strips, true, first_poly + piece.polys, part, face_cell);
    const int64_t cells = first_poly + piece.polys + piece.strips;
    for (const ArrayRef& a : piece.arrays) {
      if (a.section != "CellData" || a.components != 1 || a.name.empty() ||
          a.type == Scalar::kF32 || a.type == Scalar::kF64) {
        continue;
      }
      const auto v = values<int64_t>(a, cells);
      auto& out = part.face_ints[a.name];
      for (const int64_t c : face_cell) out.push_back(static_cast<int32_t>(v[c]));
    }
    // Append the piece, shifting its indices.
    const auto shift = static_cast<int32_t>(soup.points.size());
    const size_t faces_before = soup.faces.size();
    soup.points.insert(soup.points.end(), part.points.begin(), part.points.end());
    for (auto& f : part.faces) {
      for (auto& v : f) v += shift;
      soup.faces.push_back(std::move(f));
    }
    for (auto& [name, vals] : part.face_ints) {
      auto& out = soup.face_ints[name];
      out.resize(faces_before, 0);
      out.insert(out.end(), vals.begin(), vals.end());
    }
    for (auto& [name, vals] : soup.face_ints) vals.resize(soup.faces.size(), 0);
  }

  std::string_view xml_;
  const std::filesystem::path& path_;
  bool big_endian_ = false;
  size_t header_size_ = 4;
  bool compressed_ = false;
  bool raw_ = false;
  std::string_view appended_;
  std::vector<PieceRefs> pieces_;
};

}  // namespace

PolygonSoup read_vtp(std::string_view data, const std::filesystem::path& path) {
  return VtpReader(data, path).read();
}

std::string write_vtp(const PolygonSoup& soup) {
  std::string out =
      "<?xml version=\"1.0\"?>\n"
      "<VTKFile type=\"PolyData\" version=\"0.1\" byte_order=\"LittleEndian\">\n"
      "  <PolyData>\n";
  out += "    <Piece NumberOfPoints=\"" + std::to_string(soup.points.size()) +
         "\" NumberOfVerts=\"0\" NumberOfLines=\"0\" NumberOfStrips=\"0\" NumberOfPolys=\"" +
         std::to_string(soup.faces.size()) + "\">\n";
  if (!soup.face_ints.empty()) {
    out += "      <CellData>\n";
    for (const auto& [name, values] : soup.face_ints) {
      if (name.find_first_of("\"<>&") != std::string::npos) {
        throw InvalidInput("mesh", "VTP: face property name '" + name + "' has XML characters");
      }
      out += "        <DataArray type=\"Int32\" Name=\"" + name + "\" format=\"ascii\">\n";
      for (const int32_t v : values) {
        append_number(out, int64_t{v});
        out += ' ';
      }
      out += "\n        </DataArray>\n";
    }
    out += "      </CellData>\n";
  }
  out +=
      "      <Points>\n        <DataArray type=\"Float64\" Name=\"Points\" "
      "NumberOfComponents=\"3\" format=\"ascii\">\n";
  for (const auto& p : soup.points) {
    for (int k = 0; k < 3; ++k) {
      append_number(out, p[k]);
      out += k < 2 ? ' ' : '\n';
    }
  }
  out +=
      "        </DataArray>\n      </Points>\n      <Polys>\n"
      "        <DataArray type=\"Int64\" Name=\"connectivity\" format=\"ascii\">\n";
  for (const auto& f : soup.faces) {
    for (const int32_t v : f) {
      append_number(out, int64_t{v});
      out += ' ';
    }
    out += '\n';
  }
  out +=
      "        </DataArray>\n"
      "        <DataArray type=\"Int64\" Name=\"offsets\" format=\"ascii\">\n";
  int64_t offset = 0;
  for (const auto& f : soup.faces) {
    offset += static_cast<int64_t>(f.size());
    append_number(out, offset);
    out += '\n';
  }
  out += "        </DataArray>\n      </Polys>\n    </Piece>\n  </PolyData>\n</VTKFile>\n";
  return out;
}

}  // namespace angiomesh::mesh::detail
