#pragma once
// A small zip reader for DICOM series uploads: stored and deflated entries, read through the
// central directory, CRC-checked, with limits against zip bombs and path traversal.
#include <cstdint>
#include <filesystem>

namespace angiomesh::server {

struct ZipLimits {
  int64_t max_total_bytes = int64_t{4} << 30;  // refuse archives that inflate past this, bytes
  int max_entries = 100000;                     // refuse archives with more entries
};

struct ZipResult {
  int files = 0;          // regular files written
  int64_t bytes = 0;      // total uncompressed bytes written
};

// Extracts `zip` into `folder` (created). Directory structure is flattened: each entry is written
// as <folder>/<index>-<basename> so no entry can escape the folder. Throws InvalidInput (stage
// "volume") naming the entry on a malformed archive, an unsupported method, encryption, a CRC
// mismatch, or a limit, and InternalError on I/O failure.
ZipResult extract_zip(const std::filesystem::path& zip, const std::filesystem::path& folder,
                      const ZipLimits& limits = {});

}  // namespace angiomesh::server
