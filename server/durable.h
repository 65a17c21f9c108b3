#pragma once
// Durable files for the blob folder: every blob is written to a ".partial" name, fsynced, renamed
// into place and its folder fsynced, so a crash leaves either the whole file or a partial one
// that startup removes (remove_partials). Plus SHA-256 helpers.
#include <cstdint>
#include <filesystem>
#include <memory>
#include <string>
#include <string_view>

namespace angiomesh::server {

// Incremental SHA-256; hex() gives the lowercase hex digest and ends the computation.
class Sha256 {
 public:
  Sha256();
  ~Sha256();
  Sha256(const Sha256&) = delete;
  Sha256& operator=(const Sha256&) = delete;
  void update(const void* data, size_t size);
  std::string hex();

 private:
  struct State;
  std::unique_ptr<State> state_;
};

std::string sha256_hex(std::string_view bytes);
// SHA-256 of a whole file. Throws InternalError when it cannot be read.
std::string sha256_file(const std::filesystem::path& path);

// A file being written: append() to "<final>.partial…", commit() makes it durable under its final
// name. Destroying an uncommitted file removes the partial file.
class DurableFile {
 public:
  explicit DurableFile(std::filesystem::path final_path);  // throws InternalError
  ~DurableFile();
  DurableFile(const DurableFile&) = delete;
  DurableFile& operator=(const DurableFile&) = delete;
  void append(const void* data, size_t size);  // throws InternalError (disk full, ...)
  // fsync, rename to the final path, fsync the folder. Throws InternalError.
  void commit();
  int64_t bytes() const { return bytes_; }
  const std::filesystem::path& final_path() const { return final_; }

 private:
  std::filesystem::path final_, partial_;
  int fd_ = -1;
  int64_t bytes_ = 0;
  bool committed_ = false;
};

// The partial name used for `final_path` ("x.partial.ply" for "x.ply") so that writers that pick
// the format by extension still see the right one.
std::filesystem::path partial_path(const std::filesystem::path& final_path);
// Makes an already written file durable under `final_path` (fsync file, rename, fsync folder).
void commit_file(const std::filesystem::path& written, const std::filesystem::path& final_path);
// Removes every "*.partial*" file below `root`; returns how many were removed.
int remove_partials(const std::filesystem::path& root);
void fsync_dir(const std::filesystem::path& dir);

}  // namespace angiomesh::server
