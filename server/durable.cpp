#include "durable.h"

#include "angiomesh/util/error.h"

#include <openssl/evp.h>

#include <cerrno>
#include <cstring>
#include <fcntl.h>
#include <fstream>
#include <unistd.h>
#include <vector>

namespace angiomesh::server {

namespace fs = std::filesystem;

namespace {

std::string errno_text(const std::string& what, const fs::path& path) {
  return what + " " + path.string() + ": " + std::strerror(errno);
}

void fsync_path(const fs::path& path, int flags) {
  const int fd = ::open(path.c_str(), flags | O_CLOEXEC);
  if (fd < 0) throw InternalError("store", errno_text("cannot open", path));
  const int rc = ::fsync(fd);
  ::close(fd);
  if (rc != 0) throw InternalError("store", errno_text("cannot fsync", path));
}

}  // namespace

struct Sha256::State {
  EVP_MD_CTX* ctx = nullptr;
};

Sha256::Sha256() : state_(std::make_unique<State>()) {
  state_->ctx = EVP_MD_CTX_new();
  if (!state_->ctx || EVP_DigestInit_ex(state_->ctx, EVP_sha256(), nullptr) != 1)
    throw InternalError("store", "cannot initialise SHA-256");
}

Sha256::~Sha256() { EVP_MD_CTX_free(state_->ctx); }

void Sha256::update(const void* data, size_t size) {
  EVP_DigestUpdate(state_->ctx, data, size);
}

std::string Sha256::hex() {
  unsigned char digest[EVP_MAX_MD_SIZE];
  unsigned int length = 0;
  EVP_DigestFinal_ex(state_->ctx, digest, &length);
  static constexpr char kHex[] = "0123456789abcdef";
  std::string out;
  for (unsigned int i = 0; i < length; ++i) {
    out += kHex[digest[i] >> 4];
    out += kHex[digest[i] & 15];
  }
  return out;
}

std::string sha256_hex(std::string_view bytes) {
  Sha256 sha;
  sha.update(bytes.data(), bytes.size());
  return sha.hex();
}

std::string sha256_file(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InternalError("store", "cannot read " + path.string());
  Sha256 sha;
  std::vector<char> buffer(1 << 16);
  while (in) {
    in.read(buffer.data(), static_cast<std::streamsize>(buffer.size()));
    sha.update(buffer.data(), static_cast<size_t>(in.gcount()));
  }
  return sha.hex();
}

fs::path partial_path(const fs::path& final_path) {
  fs::path p = final_path;
  std::string name = final_path.filename().string();
  const auto dot = name.find('.');
  if (dot == std::string::npos || dot == 0) return p += ".partial";
  return p.replace_filename(name.substr(0, dot) + ".partial" + name.substr(dot));
}

void fsync_dir(const fs::path& dir) { fsync_path(dir, O_RDONLY | O_DIRECTORY); }

void commit_file(const fs::path& written, const fs::path& final_path) {
  fsync_path(written, O_RDONLY);
  std::error_code ec;
  fs::rename(written, final_path, ec);
  if (ec) throw InternalError("store", "cannot rename to " + final_path.string() + ": " + ec.message());
  fsync_dir(final_path.parent_path());
}

int remove_partials(const fs::path& root) {
  int removed = 0;
  std::error_code ec;
  if (!fs::exists(root, ec)) return 0;
  std::vector<fs::path> doomed;
  for (auto it = fs::recursive_directory_iterator(root, ec); it != fs::recursive_directory_iterator();
       it.increment(ec)) {
    if (ec) break;
    if (it->path().filename().string().find(".partial") != std::string::npos) doomed.push_back(it->path());
  }
  for (const auto& p : doomed) removed += static_cast<int>(fs::remove_all(p, ec) > 0);
  return removed;
}

DurableFile::DurableFile(fs::path final_path)
    : final_(std::move(final_path)), partial_(partial_path(final_)) {
  fd_ = ::open(partial_.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0600);
  if (fd_ < 0) throw InternalError("store", errno_text("cannot create", partial_));
}

DurableFile::~DurableFile() {
  if (fd_ >= 0) ::close(fd_);
  if (!committed_) {
    std::error_code ec;
    fs::remove(partial_, ec);
  }
}

void DurableFile::append(const void* data, size_t size) {
  const char* p = static_cast<const char*>(data);
  while (size > 0) {
    const ssize_t n = ::write(fd_, p, size);
    if (n < 0) {
      if (errno == EINTR) continue;
      throw InternalError("store", errno_text("cannot write", partial_));
    }
    p += n;
    size -= static_cast<size_t>(n);
    bytes_ += n;
  }
}

void DurableFile::commit() {
  if (::fsync(fd_) != 0) throw InternalError("store", errno_text("cannot fsync", partial_));
  ::close(fd_);
  fd_ = -1;
  std::error_code ec;
  fs::rename(partial_, final_, ec);
  if (ec) throw InternalError("store", "cannot rename to " + final_.string() + ": " + ec.message());
  committed_ = true;
  fsync_dir(final_.parent_path());
}

}  // namespace angiomesh::server
