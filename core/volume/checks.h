#pragma once
// Private to core/volume: checks shared by the readers, from_raw and the ITK bridge, and the header
// pre-flight of each file format (done without ITK, before any allocation of the declared size).
// Free of Eigen on purpose: ITK 5.2's ImageIOBase pulls its bundled Eigen 3.3 (itkeigen), which
// cannot share a translation unit with the system Eigen 3.4 that volume.h includes.
#include <array>
#include <cstdint>
#include <filesystem>
#include <string>
#include <utility>
#include <vector>

namespace angiomesh::volume::detail {

inline constexpr const char* kStage = "volume";

enum class Format { kNifti, kNrrd, kMetaImage, kVtk, kDicom };

// "nifti", "nrrd", "metaimage", "vtk", "dicom" (VolumeInfo::format).
const char* format_name(Format format);

// Format chosen by the file name (.nii, .nii.gz, .nrrd, .nhdr, .mha, .mhd, .vtk); a folder is
// DICOM. Throws InvalidInput naming the extension when it is not one of those.
Format format_of(const std::filesystem::path& path);
bool is_gzip_name(const std::filesystem::path& path);  // name ends in .gz

// Product of dims with overflow and sign checks; throws InvalidInput for a dim <= 0 and
// ResourceExhausted when the product exceeds max_voxels. `what` names the source in messages.
int64_t checked_voxel_count(const std::vector<int64_t>& dims, int64_t max_voxels,
                            const std::string& what);

// Throws InvalidInput unless every spacing is finite and > 0.
void check_spacing(const std::vector<double>& spacing, const std::string& what);

// Where and how a NIfTI file stores its voxels (from its header).
struct NiftiLayout {
  int64_t data_offset = 0;      // vox_offset, bytes from the start of the (inflated) file
  int datatype = 0;             // NIFTI_TYPE_* code
  bool swap = false;            // file byte order differs from this machine's
  double slope = 1, inter = 0;  // scl_slope / scl_inter as applied (1, 0 when unscaled)
  bool gzip = false;
  // NIfTI-2 (which ITK 5.2's NiftiImageIO cannot read): the frame in LPS, from the sform when
  // sform_code > 0, else the qform when qform_code > 0, else diag(pixdim) at the origin.
  int version = 1;
  std::array<int64_t, 3> dims{1, 1, 1};
  std::array<double, 3> spacing{1, 1, 1};
  std::array<double, 3> origin{0, 0, 0};
  std::array<double, 9> direction{1, 0, 0, 0, 1, 0, 0, 0, 1};  // column-major, column d = axis d
};

// What the pre-flight learnt from the header.
struct HeaderFacts {
  std::string pixel_type;   // on-disk component type in ITK's spelling, empty when unknown
  int64_t voxel_count = 0;  // declared voxels (already checked against max_voxels)
  NiftiLayout nifti;        // NIfTI only
};

// Each pre-flight checks the magic, the declared dims against max_voxels, the spacing, and the
// declared data bytes against the file (size or, for gzip, the bounded inflated length). They
// throw InvalidInput / ResourceExhausted and never allocate more than a small header buffer.
HeaderFacts preflight_nifti(const std::filesystem::path& path, int64_t max_voxels);
HeaderFacts preflight_metaimage(const std::filesystem::path& path, int64_t max_voxels);
HeaderFacts preflight_nrrd(const std::filesystem::path& path, int64_t max_voxels);
HeaderFacts preflight_vtk(const std::filesystem::path& path, int64_t max_voxels);

// Decodes the n voxels of a pre-flighted NIfTI file into out (replaced), applying
// scl_slope/scl_inter, in fixed-size chunks (plain or gzip). ITK's NiftiImageIO replaces NaN by 0
// while reading, which would hide the non-finite voxels the NonFinitePolicy must see, so NIfTI
// voxels are read here (the frame still comes from ITK). Throws InvalidInput on a short file.
void read_nifti_voxels(const std::filesystem::path& path, const NiftiLayout& layout, size_t n,
                       std::vector<float>& out);

}  // namespace angiomesh::volume::detail
