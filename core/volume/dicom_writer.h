#pragma once
// Writing a volume as a DICOM series (one CT Image Storage file per k-slice, int16 voxels), through
// ITK's GDCMImageIO. Used by tests to build DICOM folders in code, and to export volumes to
// DICOM-only viewers. The voxels are rounded and clamped to int16; rescale slope 1, intercept 0.
#include "angiomesh/volume/volume.h"

#include <filesystem>
#include <string>

namespace angiomesh::volume {

struct DicomSeriesOptions {
  std::string series_uid;             // SeriesInstanceUID; empty = a new 2.25.* UID
  std::string study_uid;              // StudyInstanceUID; empty = a new 2.25.* UID
  int first_instance = 1;             // InstanceNumber of slice k = 0 (also in the file name)
  std::string file_prefix = "slice";  // files are <dir>/<prefix><instance>.dcm
};

// Writes volume.dims[2] files into dir (created if missing). Slice k sits at
// volume.to_physical({0, 0, k}) with the volume's direction and spacing. Throws InvalidInput when
// the volume is malformed or a file cannot be written.
void write_dicom_series(const Volume& volume, const std::filesystem::path& dir,
                        const DicomSeriesOptions& options = {});

}  // namespace angiomesh::volume
