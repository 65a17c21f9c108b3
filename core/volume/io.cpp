// Stage 1 file I/O: format by name, header pre-flight (preflight.cpp, before anything of the
// declared size is allocated), ITK's readers and writers (itk_io.cpp), then the NaN/Inf policy.
#include "angiomesh/volume/io.h"

#include "angiomesh/util/error.h"
#include "angiomesh/volume/dicom_writer.h"
#include "angiomesh/volume/internal.h"
#include "angiomesh/volume/itk_io.h"

#include <spdlog/spdlog.h>

#include <chrono>
#include <limits>
#include <random>

namespace angiomesh::volume {
namespace {

namespace fs = std::filesystem;
using detail::Format;
using detail::kStage;

[[noreturn]] void invalid(const std::string& message) {
  throw InvalidInput(kStage, message);
}

detail::PlainImage plain_header(const Volume& volume) {
  detail::PlainImage plain;
  plain.dims = volume.dims;
  for (int d = 0; d < 3; ++d) {
    plain.spacing[d] = volume.spacing[d];
    plain.origin[d] = volume.origin[d];
    for (int r = 0; r < 3; ++r) plain.direction[r + 3 * d] = volume.direction(r, d);
  }
  return plain;
}

void check_writable(const Volume& volume, const std::string& what) {
  const std::vector<int64_t> dims(volume.dims.begin(), volume.dims.end());
  const int64_t voxels =
      detail::checked_voxel_count(dims, std::numeric_limits<int64_t>::max(), what);
  if (static_cast<int64_t>(volume.data.size()) != voxels) {
    invalid(what + ": the volume holds " + std::to_string(volume.data.size()) +
            " intensities for " + std::to_string(voxels) + " voxels");
  }
  detail::check_spacing({volume.spacing[0], volume.spacing[1], volume.spacing[2]}, what);
  if (!volume.origin.allFinite() || !volume.direction.allFinite()) {
    invalid(what + ": origin or direction is not finite");
  }
}

// 2.25.<decimal> is DICOM's scheme for UIDs made without a registered root (PS3.5 B.2).
std::string new_uid() {
  std::random_device rd;
  std::mt19937_64 rng((static_cast<uint64_t>(rd()) << 32) ^ rd());
  return "2.25." + std::to_string(rng() % 9000000000000000000ULL + 1000000000000000000ULL) +
         std::to_string(rng() % 1000000000000000000ULL);
}

}  // namespace

Volume read(const fs::path& path, const ReadOptions& options, VolumeInfo* info) {
  const auto start = std::chrono::steady_clock::now();
  std::error_code ec;
  if (!fs::exists(path, ec)) invalid("missing file: " + path.string() + " does not exist");
  const Format format = detail::format_of(path);
  if (format != Format::kDicom && !fs::is_regular_file(path, ec)) {
    invalid(path.string() + " is not a regular file");
  }
  if (options.max_voxels <= 0) invalid("ReadOptions::max_voxels must be > 0");

  detail::HeaderFacts facts;
  switch (format) {
    case Format::kNifti:
      facts = detail::preflight_nifti(path, options.max_voxels);
      break;
    case Format::kNrrd:
      facts = detail::preflight_nrrd(path, options.max_voxels);
      break;
    case Format::kMetaImage:
      facts = detail::preflight_metaimage(path, options.max_voxels);
      break;
    case Format::kVtk:
      facts = detail::preflight_vtk(path, options.max_voxels);
      break;
    case Format::kDicom:
      break;
  }
  detail::PlainImage image;
  if (format == Format::kDicom) {
    image = detail::itk_read_dicom(path, options.dicom_series_uid, options.max_voxels);
  } else if (format == Format::kNifti && facts.nifti.version == 2) {
    image.dims = facts.nifti.dims;
    image.spacing = facts.nifti.spacing;
    image.origin = facts.nifti.origin;
    image.direction = facts.nifti.direction;
    image.file_bytes = static_cast<int64_t>(fs::file_size(path));
  } else {
    image = detail::itk_read_file(path, format, options.max_voxels, format != Format::kNifti);
  }
  if (format == Format::kNifti) {
    if (image.dims[0] * image.dims[1] * image.dims[2] != facts.voxel_count) {
      invalid(path.filename().string() + ": ITK and the NIfTI header disagree on the dims");
    }
    detail::read_nifti_voxels(path, facts.nifti, static_cast<size_t>(facts.voxel_count),
                              image.data);
  }

  Volume volume;
  volume.dims = image.dims;
  for (int d = 0; d < 3; ++d) {
    volume.spacing[d] = image.spacing[d];
    volume.origin[d] = image.origin[d];
    for (int r = 0; r < 3; ++r) volume.direction(r, d) = image.direction[r + 3 * d];
  }
  volume.data = std::move(image.data);
  const auto [lo, hi] = detail::apply_non_finite_policy(
      volume.data, volume.dims, options.non_finite, path.filename().string());
  if (info) {
    info->format = detail::format_name(format);
    info->pixel_type = facts.pixel_type.empty() ? image.pixel_type : facts.pixel_type;
    info->min = lo;
    info->max = hi;
    info->series_uid = image.series_uid;
    info->file_bytes = image.file_bytes;
  }
  spdlog::debug("read {} ({}x{}x{} {}) in {:.3f} s", path.string(), volume.dims[0], volume.dims[1],
                volume.dims[2], detail::format_name(format),
                std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
  return volume;
}

void write(const Volume& volume, const fs::path& path) {
  const std::string what = "writing " + path.filename().string();
  const Format format = detail::format_of(path);
  if (format != Format::kNifti && format != Format::kNrrd && format != Format::kMetaImage) {
    invalid(what + ": volumes are written as .nii, .nii.gz, .nrrd, .nhdr, .mha or .mhd");
  }
  check_writable(volume, what);
  detail::itk_write(plain_header(volume), volume.data.data(), volume.data.size(), path, format,
                    detail::is_gzip_name(path));
}

void write_dicom_series(const Volume& volume, const fs::path& dir,
                        const DicomSeriesOptions& options) {
  const std::string what = "writing a DICOM series to " + dir.string();
  check_writable(volume, what);
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) invalid(what + ": " + ec.message());
  detail::DicomSliceTags tags;
  tags.series_uid = options.series_uid.empty() ? new_uid() : options.series_uid;
  tags.study_uid = options.study_uid.empty() ? new_uid() : options.study_uid;
  tags.frame_of_reference_uid = new_uid();
  tags.slice_thickness = volume.spacing[2];
  const int64_t per_slice = volume.dims[0] * volume.dims[1];
  for (int64_t k = 0; k < volume.dims[2]; ++k) {
    detail::PlainImage slice = plain_header(volume);
    slice.dims[2] = 1;
    const Eigen::Vector3d position =
        volume.to_physical(Eigen::Vector3d(0, 0, static_cast<double>(k)));
    for (int d = 0; d < 3; ++d) slice.origin[d] = position[d];
    slice.data.assign(volume.data.begin() + k * per_slice,
                      volume.data.begin() + (k + 1) * per_slice);
    tags.instance_number = options.first_instance + static_cast<int>(k);
    tags.sop_instance_uid = tags.series_uid + "." + std::to_string(tags.instance_number);
    detail::itk_write_dicom_slice(
        slice, dir / (options.file_prefix + std::to_string(tags.instance_number) + ".dcm"), tags);
  }
}

}  // namespace angiomesh::volume
