// `angiomesh inspect FILE|DIR`: the header and intensity range of a volume, for people and (--json)
// for scripts.
#include "commands.h"

#include "angiomesh/volume/io.h"

#include <nlohmann/json.hpp>

#include <iomanip>
#include <iostream>
#include <memory>
#include <sstream>

namespace angiomesh::cli {
namespace {

struct InspectArgs {
  std::string path;
  bool json = false;
  std::string series_uid;
};

std::string join(const Eigen::Vector3d& v) {
  std::ostringstream s;
  // + 0.0 prints -0 (from negated direction entries) as 0.
  s << std::setprecision(6) << v[0] + 0.0 << " " << v[1] + 0.0 << " " << v[2] + 0.0;
  return s.str();
}

void inspect(const InspectArgs& args) {
  volume::ReadOptions options;
  options.dicom_series_uid = args.series_uid;
  // inspect reports what is in the file; NaN/Inf voxels are still refused by the default policy so
  // that a file the pipeline would reject does not look healthy here.
  volume::VolumeInfo info;
  const Volume v = volume::read(args.path, options, &info);

  if (args.json) {
    nlohmann::json direction = nlohmann::json::array();
    for (int r = 0; r < 3; ++r) {
      direction.push_back({v.direction(r, 0), v.direction(r, 1), v.direction(r, 2)});
    }
    nlohmann::json out = {
        {"path", args.path},
        {"format", info.format},
        {"pixel_type", info.pixel_type},
        {"dims", {v.dims[0], v.dims[1], v.dims[2]}},
        {"voxels", v.voxel_count()},
        {"spacing", {v.spacing[0], v.spacing[1], v.spacing[2]}},
        {"origin", {v.origin[0], v.origin[1], v.origin[2]}},
        {"direction", direction},
        {"min", info.min},
        {"max", info.max},
        {"file_bytes", info.file_bytes},
    };
    if (!info.series_uid.empty()) out["series_uid"] = info.series_uid;
    std::cout << out.dump(2) << "\n";
    return;
  }
  std::cout << "file:        " << args.path << "\n"
            << "format:      " << info.format << "\n"
            << "pixel type:  " << info.pixel_type << "\n"
            << "dims:        " << v.dims[0] << " x " << v.dims[1] << " x " << v.dims[2] << "  ("
            << v.voxel_count() << " voxels)\n"
            << "spacing:     " << join(v.spacing) << " mm\n"
            << "origin:      " << join(v.origin) << " mm (LPS)\n";
  for (int r = 0; r < 3; ++r) {
    std::cout << (r == 0 ? "direction:   " : "             ") << join(v.direction.row(r)) << "\n";
  }
  std::cout << "intensity:   " << info.min << " .. " << info.max << "\n";
  if (!info.series_uid.empty()) std::cout << "series UID:  " << info.series_uid << "\n";
  std::cout << "file bytes:  " << info.file_bytes << "\n";
}

}  // namespace

void add_volume_commands(CLI::App& app) {
  auto args = std::make_shared<InspectArgs>();
  CLI::App* cmd = app.add_subcommand(
      "inspect",
      "Print a volume's header (format, dims, spacing, origin, direction, pixel type) "
      "and intensity range");
  cmd->add_option("path", args->path,
                  "Volume file (.nii, .nii.gz, .nrrd, .nhdr, .mha, .mhd, .vtk) "
                  "or DICOM folder")
      ->required();
  cmd->add_flag("--json", args->json,
                "Print one JSON object: dims, spacing, origin (arrays), direction (3 rows; columns "
                "are the axis directions, LPS), format, pixel_type, min, max");
  cmd->add_option("--series", args->series_uid,
                  "DICOM folder: SeriesInstanceUID to read (default: the series with most slices)");
  cmd->callback([args] { inspect(*args); });
}

}  // namespace angiomesh::cli
