#include "zip.h"

#include "angiomesh/util/error.h"

#include <zlib.h>

#include <algorithm>
#include <cstring>
#include <fstream>
#include <string>
#include <vector>

namespace angiomesh::server {

namespace fs = std::filesystem;

namespace {

constexpr uint32_t kEndSignature = 0x06054b50;
constexpr uint32_t kCentralSignature = 0x02014b50;
constexpr uint32_t kLocalSignature = 0x04034b50;

uint16_t u16(const unsigned char* p) { return static_cast<uint16_t>(p[0] | (p[1] << 8)); }
uint32_t u32(const unsigned char* p) {
  return static_cast<uint32_t>(p[0]) | (static_cast<uint32_t>(p[1]) << 8) |
         (static_cast<uint32_t>(p[2]) << 16) | (static_cast<uint32_t>(p[3]) << 24);
}

[[noreturn]] void bad(const std::string& message) {
  throw InvalidInput("volume", "DICOM zip: " + message);
}

class Reader {
 public:
  explicit Reader(const fs::path& path) : in_(path, std::ios::binary) {
    if (!in_) throw InternalError("volume", "cannot open " + path.string());
    in_.seekg(0, std::ios::end);
    size_ = static_cast<int64_t>(in_.tellg());
  }
  int64_t size() const { return size_; }
  std::vector<unsigned char> read(int64_t offset, int64_t count) {
    if (offset < 0 || count < 0 || offset + count > size_)
      bad("truncated archive (needs bytes " + std::to_string(offset) + ".." +
          std::to_string(offset + count) + " of " + std::to_string(size_) + ")");
    std::vector<unsigned char> out(static_cast<size_t>(count));
    in_.seekg(offset);
    in_.read(reinterpret_cast<char*>(out.data()), count);
    if (in_.gcount() != count) bad("short read at byte " + std::to_string(offset));
    return out;
  }

 private:
  std::ifstream in_;
  int64_t size_ = 0;
};

std::string safe_name(const std::string& entry, int index) {
  std::string base = entry.substr(entry.find_last_of("/\\") + 1);
  base.erase(std::remove_if(base.begin(), base.end(),
                            [](char c) { return !(std::isalnum(static_cast<unsigned char>(c)) ||
                                                  c == '.' || c == '_' || c == '-'); }),
             base.end());
  if (base.empty() || base == "." || base == "..") base = "entry";
  return std::to_string(index) + "-" + base;
}

}  // namespace

ZipResult extract_zip(const fs::path& zip, const fs::path& folder, const ZipLimits& limits) {
  Reader reader(zip);
  if (reader.size() < 22) bad("file of " + std::to_string(reader.size()) + " bytes is not a zip");
  // The end-of-central-directory record is in the last 22 + 65535 bytes.
  const int64_t tail_size = std::min<int64_t>(reader.size(), 22 + 65535);
  const auto tail = reader.read(reader.size() - tail_size, tail_size);
  int64_t end_at = -1;
  for (int64_t i = tail_size - 22; i >= 0; --i) {
    if (u32(&tail[static_cast<size_t>(i)]) == kEndSignature) {
      end_at = i;
      break;
    }
  }
  if (end_at < 0) bad("no end-of-central-directory record (not a zip, or truncated)");
  const unsigned char* end = &tail[static_cast<size_t>(end_at)];
  const int entries = u16(end + 10);
  const int64_t cd_size = u32(end + 12);
  const int64_t cd_offset = u32(end + 16);
  if (entries == 0xffff || cd_offset == 0xffffffff) bad("zip64 archives are not supported");
  if (entries > limits.max_entries)
    throw ResourceExhausted("volume", "DICOM zip has " + std::to_string(entries) +
                                          " entries, the limit is " +
                                          std::to_string(limits.max_entries));
  const auto cd = reader.read(cd_offset, cd_size);

  fs::create_directories(folder);
  ZipResult result;
  size_t pos = 0;
  for (int index = 0; index < entries; ++index) {
    if (pos + 46 > cd.size() || u32(&cd[pos]) != kCentralSignature)
      bad("central directory entry " + std::to_string(index) + " is malformed");
    const unsigned char* e = &cd[pos];
    const uint16_t flags = u16(e + 8);
    const uint16_t method = u16(e + 10);
    const uint32_t crc = u32(e + 16);
    const int64_t compressed = u32(e + 20);
    const int64_t uncompressed = u32(e + 24);
    const size_t name_len = u16(e + 28), extra_len = u16(e + 30), comment_len = u16(e + 32);
    const int64_t local_offset = u32(e + 42);
    if (pos + 46 + name_len > cd.size()) bad("entry " + std::to_string(index) + " name is truncated");
    const std::string name(reinterpret_cast<const char*>(e + 46), name_len);
    pos += 46 + name_len + extra_len + comment_len;
    if (!name.empty() && (name.back() == '/' || name.back() == '\\')) continue;  // a folder
    if (flags & 1) bad("entry '" + name + "' is encrypted");
    if (method != 0 && method != 8)
      bad("entry '" + name + "' uses compression method " + std::to_string(method) +
          " (only stored and deflate are supported)");
    result.bytes += uncompressed;
    if (result.bytes > limits.max_total_bytes)
      throw ResourceExhausted("volume", "DICOM zip inflates past the limit of " +
                                            std::to_string(limits.max_total_bytes) + " bytes");
    const auto local = reader.read(local_offset, 30);
    if (u32(local.data()) != kLocalSignature) bad("entry '" + name + "' has no local header");
    const int64_t data_offset = local_offset + 30 + u16(&local[26]) + u16(&local[28]);
    const auto packed = reader.read(data_offset, compressed);

    std::vector<unsigned char> data;
    if (method == 0) {
      if (compressed != uncompressed) bad("stored entry '" + name + "' has mismatched sizes");
      data = packed;
    } else {
      data.resize(static_cast<size_t>(uncompressed));
      z_stream z{};
      if (inflateInit2(&z, -MAX_WBITS) != Z_OK) throw InternalError("volume", "inflateInit failed");
      z.next_in = const_cast<unsigned char*>(packed.data());
      z.avail_in = static_cast<uInt>(packed.size());
      z.next_out = data.data();
      z.avail_out = static_cast<uInt>(data.size());
      const int rc = inflate(&z, Z_FINISH);
      const auto produced = static_cast<int64_t>(z.total_out);
      inflateEnd(&z);
      if (rc != Z_STREAM_END || produced != uncompressed)
        bad("entry '" + name + "' does not inflate to its declared " +
            std::to_string(uncompressed) + " bytes");
    }
    const uLong actual = crc32(0L, data.data(), static_cast<uInt>(data.size()));
    if (actual != crc) bad("entry '" + name + "' fails its CRC check");
    std::ofstream out(folder / safe_name(name, index), std::ios::binary);
    out.write(reinterpret_cast<const char*>(data.data()), static_cast<std::streamsize>(data.size()));
    if (!out) throw InternalError("volume", "cannot write extracted entry '" + name + "'");
    ++result.files;
  }
  if (result.files == 0) bad("the archive holds no files");
  return result;
}

}  // namespace angiomesh::server
