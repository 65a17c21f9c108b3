#pragma once
// Stage 1: reading and writing volumes (through ITK), raw voxels, intensity normalisation.
//
// Readers check every header against the configured limits and the file size before allocating
// anything of the declared size. All failures are angiomesh::InvalidInput (stage "volume") naming
// what is wrong; dims over the limit are ResourceExhausted.
#include "angiomesh/volume/volume.h"

#include <cstdint>
#include <filesystem>
#include <span>
#include <string>

namespace angiomesh::volume {

enum class NonFinitePolicy { kReject, kReplaceWithMinimum };

struct ReadOptions {
  int64_t max_voxels = int64_t{1} << 30;  // refuse volumes with more voxels (checked on the header)
  NonFinitePolicy non_finite = NonFinitePolicy::kReject;  // NaN/Inf intensities
  std::string dicom_series_uid;           // DICOM folder: series to read; empty = most slices
};

struct VolumeInfo {
  std::string format;       // "nifti", "nrrd", "metaimage", "vtk", "dicom"
  std::string pixel_type;   // ITK component type of the file, e.g. "short"
  double min = 0, max = 0;  // intensity range after the file's scaling (scl_slope/inter etc.)
  std::string series_uid;   // DICOM only
  int64_t file_bytes = 0;
};

// Reads .nii/.nii.gz (NIfTI-1/2, scl_slope/inter and qform/sform honoured), .nrrd/.nhdr,
// .mha/.mhd, legacy .vtk structured points, or a DICOM series folder. Intensities are raw (file
// units after scaling), not normalised.
Volume read(const std::filesystem::path& path, const ReadOptions& options = {},
            VolumeInfo* info = nullptr);

// Writes .nii/.nii.gz, .nrrd/.nhdr or .mha/.mhd (chosen by extension) with float voxels.
void write(const Volume& volume, const std::filesystem::path& path);

// Raw voxels as sent by the proto API.
enum class ScalarType { kUint8, kInt8, kUint16, kInt16, kUint32, kInt32, kFloat32, kFloat64 };
enum class ByteOrder { kLittle, kBig };
struct RawHeader {
  std::array<int64_t, 3> dims{0, 0, 0};
  Eigen::Vector3d spacing = Eigen::Vector3d::Ones();
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  Eigen::Matrix3d direction = Eigen::Matrix3d::Identity();
  ScalarType type = ScalarType::kFloat32;
  ByteOrder byte_order = ByteOrder::kLittle;
};
size_t scalar_size(ScalarType type);
// Validates the header (dims > 0, spacing finite > 0, direction orthonormal, voxel limit,
// dims*type == bytes.size()) and decodes. Throws InvalidInput / ResourceExhausted.
Volume from_raw(const RawHeader& header, std::span<const std::byte> bytes,
                const ReadOptions& options = {});

struct NormalizeOptions {
  double percentile_low = 0.5;    // robust window: this percentile maps to 0
  double percentile_high = 99.5;  // and this one to 1
  double window_low = -1;         // explicit window in raw units (used when window_high > window_low)
  double window_high = -1;
};
struct NormalizeResult {
  double low = 0, high = 1;  // the window used, raw units
};
// Maps intensities linearly so the window becomes [0,1], clamped. Throws InvalidInput on an empty
// volume or a window of zero width (a constant image).
NormalizeResult normalize(Volume& volume, const NormalizeOptions& options = {});

}  // namespace angiomesh::volume
