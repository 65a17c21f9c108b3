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

// What read() and from_raw() do with NaN/Inf intensities (after the file's own scaling):
// kReject throws InvalidInput naming how many voxels are non-finite and the first one (i,j,k);
// kReplaceWithMinimum replaces each by the smallest finite intensity (logged as a warning). A volume
// with no finite voxel is InvalidInput under both.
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
// units after scaling), not normalised. ITK 5.2 reads only NIfTI-1, so NIfTI-2 headers (frame from
// sform, else qform, else pixdim) are decoded by angiomesh itself. Only 3-D (or 2-D) scalar
// images: a 4th axis of size > 1 or several components per voxel is InvalidInput.
// Checked on the header, before the voxels are allocated: the magic, dims > 0 and their product
// against max_voxels (ResourceExhausted), spacing finite and > 0, and the declared data bytes
// against the file size (detached .raw/.nhdr data must match exactly, embedded data must be
// complete). A .nii.gz is inflated through a fixed buffer and refused once it runs more than 1 MiB
// past its declared size. DICOM: the files of one SeriesInstanceUID must share size, pixel spacing
// and orientation and lie at distinct, uniformly spaced positions without in-plane shift; the
// slice spacing is the mean step. ITK exceptions become InvalidInput with ITK's message.
Volume read(const std::filesystem::path& path, const ReadOptions& options = {},
            VolumeInfo* info = nullptr);

// Writes .nii/.nii.gz, .nrrd/.nhdr or .mha/.mhd (chosen by extension) with float voxels.
// Throws InvalidInput for another extension, a malformed volume or a failed write.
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
// Maps intensities linearly so the window becomes [0,1], clamped. Percentiles are exact (linear
// interpolation between ranks, as numpy) from a histogram with per-bin min/max: no copy or sort.
// When the percentile window has zero width but the image is not constant (e.g. > 99.5 % zeroed
// background) the full [min, max] is used, with a warning. Throws InvalidInput on an empty volume,
// NaN/Inf intensities, percentiles outside 0 <= low < high <= 100, or a constant image.
NormalizeResult normalize(Volume& volume, const NormalizeOptions& options = {});

}  // namespace angiomesh::volume
