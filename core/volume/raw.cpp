// Raw voxels with an explicit header (the proto API's path into stage 1).
#include "angiomesh/util/error.h"
#include "angiomesh/volume/internal.h"
#include "angiomesh/volume/io.h"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstring>
#include <sstream>

namespace angiomesh::volume {
namespace {

using detail::kStage;

[[noreturn]] void invalid(const std::string& message) {
  throw InvalidInput(kStage, message);
}

template <class T>
void decode(std::span<const std::byte> bytes, bool swap, std::vector<float>& out) {
  const size_t n = out.size();
  const std::byte* p = bytes.data();
  for (size_t i = 0; i < n; ++i, p += sizeof(T)) {
    std::array<std::byte, sizeof(T)> raw;
    std::memcpy(raw.data(), p, sizeof(T));
    if (swap) std::reverse(raw.begin(), raw.end());
    out[i] = static_cast<float>(std::bit_cast<T>(raw));
  }
}

}  // namespace

size_t scalar_size(ScalarType type) {
  switch (type) {
    case ScalarType::kUint8:
    case ScalarType::kInt8:
      return 1;
    case ScalarType::kUint16:
    case ScalarType::kInt16:
      return 2;
    case ScalarType::kUint32:
    case ScalarType::kInt32:
    case ScalarType::kFloat32:
      return 4;
    case ScalarType::kFloat64:
      return 8;
  }
  invalid("unknown scalar type " + std::to_string(static_cast<int>(type)));
}

Volume from_raw(const RawHeader& header, std::span<const std::byte> bytes,
                const ReadOptions& options) {
  const std::string what = "raw volume";
  const std::vector<int64_t> dims(header.dims.begin(), header.dims.end());
  const int64_t voxels = detail::checked_voxel_count(dims, options.max_voxels, what);
  detail::check_spacing({header.spacing[0], header.spacing[1], header.spacing[2]}, what);
  if (!header.origin.allFinite()) invalid(what + ": origin is not finite");
  if (!header.direction.allFinite()) invalid(what + ": direction is not finite");
  const double off_identity =
      (header.direction.transpose() * header.direction - Eigen::Matrix3d::Identity())
          .cwiseAbs()
          .maxCoeff();
  if (off_identity > 1e-4) {
    std::ostringstream m;
    m << what << ": direction is not orthonormal (|D^T D - I| = " << off_identity << ")";
    invalid(m.str());
  }
  const size_t size = scalar_size(header.type);
  const uint64_t expected = static_cast<uint64_t>(voxels) * size;  // voxels <= max_voxels
  if (bytes.size() != expected) {
    invalid("dims x type != bytes: " + what + " " + std::to_string(dims[0]) + "x" +
            std::to_string(dims[1]) + "x" + std::to_string(dims[2]) + " of " +
            std::to_string(size) + "-byte voxels needs " + std::to_string(expected) +
            " bytes, got " + std::to_string(bytes.size()));
  }

  Volume volume;
  volume.dims = header.dims;
  volume.spacing = header.spacing;
  volume.origin = header.origin;
  volume.direction = header.direction;
  volume.data.resize(static_cast<size_t>(voxels));
  const bool swap =
      (header.byte_order == ByteOrder::kBig) != (std::endian::native == std::endian::big);
  switch (header.type) {
    case ScalarType::kUint8:
      decode<uint8_t>(bytes, swap, volume.data);
      break;
    case ScalarType::kInt8:
      decode<int8_t>(bytes, swap, volume.data);
      break;
    case ScalarType::kUint16:
      decode<uint16_t>(bytes, swap, volume.data);
      break;
    case ScalarType::kInt16:
      decode<int16_t>(bytes, swap, volume.data);
      break;
    case ScalarType::kUint32:
      decode<uint32_t>(bytes, swap, volume.data);
      break;
    case ScalarType::kInt32:
      decode<int32_t>(bytes, swap, volume.data);
      break;
    case ScalarType::kFloat32:
      decode<float>(bytes, swap, volume.data);
      break;
    case ScalarType::kFloat64:
      decode<double>(bytes, swap, volume.data);
      break;
  }
  detail::apply_non_finite_policy(volume.data, volume.dims, options.non_finite, what);
  return volume;
}

}  // namespace angiomesh::volume
