#pragma once
// Private to core/mesh: the per-format readers and writers behind mesh::read / mesh::write, and
// the small parsing helpers they share. Every reader takes the whole file as bytes and throws
// InvalidInput("mesh", "<file>: <what>") through fail().
#include "angiomesh/mesh/mesh.h"

#include <charconv>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <string>
#include <string_view>
#include <type_traits>

namespace angiomesh::mesh::detail {

[[noreturn]] void fail(const std::filesystem::path& path, const std::string& what);

// Checks what every reader promises: faces with >= 3 vertices, indices in range, finite points,
// one value per face in each face_ints array.
void validate(const PolygonSoup& soup, const std::filesystem::path& path);

PolygonSoup read_obj(std::string_view data, const std::filesystem::path& path);
PolygonSoup read_off(std::string_view data, const std::filesystem::path& path);
PolygonSoup read_stl(std::string_view data, const std::filesystem::path& path);
PolygonSoup read_ply(std::string_view data, const std::filesystem::path& path);
PolygonSoup read_vtk(std::string_view data, const std::filesystem::path& path);
PolygonSoup read_vtp(std::string_view data, const std::filesystem::path& path);

std::string write_obj(const PolygonSoup& soup);
std::string write_off(const PolygonSoup& soup);
std::string write_stl(const PolygonSoup& soup);
std::string write_ply(const PolygonSoup& soup);
std::string write_vtk(const PolygonSoup& soup);
std::string write_vtp(const PolygonSoup& soup);

// VTK cells (offsets: n+1 entries starting at 0, into connectivity) appended as faces: polygons as
// they are, each triangle strip as its triangles (alternate ones flipped to keep orientation).
// face_cell receives, per new face, first_cell + the cell's index (to map cell data to faces).
void append_vtk_cells(const std::vector<int64_t>& offsets, const std::vector<int64_t>& connectivity,
                      bool strips, int64_t first_cell, PolygonSoup& soup,
                      std::vector<int64_t>& face_cell, const std::filesystem::path& path);

// Whether a face uses a vertex twice (quadratic for small faces, sorted for large ones).
bool has_repeated_vertex(const std::vector<int32_t>& face);

// Shortest text that reads back to the same double.
inline void append_number(std::string& out, double v) {
  char buffer[32];
  const auto r = std::to_chars(buffer, buffer + sizeof buffer, v);
  out.append(buffer, r.ptr);
}
inline void append_number(std::string& out, int64_t v) {
  char buffer[24];
  const auto r = std::to_chars(buffer, buffer + sizeof buffer, v);
  out.append(buffer, r.ptr);
}

// One "n v0 v1 … v(n-1)" line per face, the face list of OFF and legacy VTK.
inline void append_face_lines(std::string& out, const PolygonSoup& soup) {
  for (const auto& f : soup.faces) {
    append_number(out, static_cast<int64_t>(f.size()));
    for (const int32_t v : f) {
      out += ' ';
      append_number(out, int64_t{v});
    }
    out += '\n';
  }
}

template <typename T>
void append_binary(std::string& out, T value) {
  static_assert(std::is_trivially_copyable_v<T>);
  char bytes[sizeof(T)];
  std::memcpy(bytes, &value, sizeof(T));
  out.append(bytes, sizeof(T));
}

// Whitespace-separated tokens over a text, with line tracking for messages.
class Tokens {
 public:
  explicit Tokens(std::string_view text, size_t pos = 0) : text_(text), pos_(pos) {}

  // Next token, empty at the end.
  std::string_view next() {
    skip_space();
    const size_t start = pos_;
    while (pos_ < text_.size() && !is_space(text_[pos_])) ++pos_;
    return text_.substr(start, pos_ - start);
  }
  // Rest of the current line (without the newline), and moves past it.
  std::string_view line() {
    const size_t start = pos_;
    while (pos_ < text_.size() && text_[pos_] != '\n') ++pos_;
    std::string_view l = text_.substr(start, pos_ - start);
    if (pos_ < text_.size()) ++pos_;
    if (!l.empty() && l.back() == '\r') l.remove_suffix(1);
    return l;
  }
  bool at_end() {
    skip_space();
    return pos_ >= text_.size();
  }
  size_t pos() const { return pos_; }
  size_t remaining() const { return text_.size() - pos_; }
  // 1-based line number of the current position (computed on demand, for messages).
  size_t line_number() const;

  static bool is_space(char c) {
    return c == ' ' || c == '\t' || c == '\n' || c == '\r' || c == '\f' || c == '\v';
  }

 private:
  void skip_space() {
    while (pos_ < text_.size() && is_space(text_[pos_])) ++pos_;
  }
  std::string_view text_;
  size_t pos_;
};

// Parses a whole token as a number; false when it is not one.
bool parse_double(std::string_view token, double& value);
bool parse_int(std::string_view token, int64_t& value);

}  // namespace angiomesh::mesh::detail
