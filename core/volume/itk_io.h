#pragma once
// Private to core/volume: the only door to ITK. Plain arrays instead of Eigen types because ITK
// 5.2's ImageIOBase drags in its bundled Eigen 3.3, which cannot share a translation unit with the
// system Eigen 3.4 (see checks.h). io.cpp converts to and from Volume.
#include "angiomesh/volume/checks.h"

#include <array>
#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

namespace angiomesh::volume::detail {

// A 3-D scalar image as ITK gives it: LPS frame, direction column d = axis d, stored column-major
// (direction[r + 3 * d]), voxels i fastest.
struct PlainImage {
  std::array<int64_t, 3> dims{1, 1, 1};
  std::array<double, 3> spacing{1, 1, 1};
  std::array<double, 3> origin{0, 0, 0};
  std::array<double, 9> direction{1, 0, 0, 0, 1, 0, 0, 0, 1};
  std::vector<float> data;
  std::string pixel_type;  // ITK's component type as read (after the reader's own rescaling)
  std::string series_uid;  // DICOM only
  int64_t file_bytes = 0;  // bytes of the file(s) read
};

// Reads one file with the ImageIO of `format` (not kDicom): ReadImageInformation, the checks of the
// header as ITK understood it (components, dims over max_voxels, spacing, legacy VTK data bytes),
// then the voxels. ITK exceptions become InvalidInput with ITK's message trimmed.
// With read_voxels false only the header is read (data stays empty).
PlainImage itk_read_file(const std::filesystem::path& path, Format format, int64_t max_voxels,
                         bool read_voxels = true);

// Reads the DICOM series `series_uid` (empty: the one with most files) of a folder with GDCM,
// after checking that its slices form one regular grid. Throws InvalidInput naming the problem.
PlainImage itk_read_dicom(const std::filesystem::path& dir, const std::string& series_uid,
                          int64_t max_voxels);

// Writes the n float voxels at `data` with the frame of `header` (its data is ignored) as
// .nii/.nii.gz/.nrrd/.nhdr/.mha/.mhd by `format`; gzip when `compress`. No copy of the voxels.
void itk_write(const PlainImage& header, const float* data, size_t n,
               const std::filesystem::path& path, Format format, bool compress);

// Writes one int16 DICOM file (CT Image Storage) holding a single slice of `image` (dims[2] == 1).
struct DicomSliceTags {
  std::string study_uid, series_uid, frame_of_reference_uid, sop_instance_uid;
  int instance_number = 1;
  double slice_thickness = 1;
};
void itk_write_dicom_slice(const PlainImage& slice, const std::filesystem::path& file,
                           const DicomSliceTags& tags);

}  // namespace angiomesh::volume::detail
