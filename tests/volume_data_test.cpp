// Stage 1 on the real volumes of ../shared/data (label: data). Dims, spacing and the intensity
// maximum are parsed from each folder's SOURCE.txt; origins, directions and the voxel values at
// named indices are quoted from SOURCE.txt here (their wording differs per file). Skips when the
// data folder is absent.
#include "angiomesh/util/error.h"
#include "angiomesh/volume/io.h"
#include "support/test_support.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <fstream>
#include <regex>
#include <sstream>

namespace angiomesh::volume {
namespace {

namespace fs = std::filesystem;

struct Expected {
  std::array<int64_t, 3> dims{};
  Eigen::Vector3d spacing = Eigen::Vector3d::Zero();
  double max = 0;
};

std::string slurp(const fs::path& path) {
  std::ifstream in(path);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

// Reads "<dims_key> A x B x C" (or "A B C"), "<spacing_key> a x b x c" and "<max_key> 0 .. max"
// from a SOURCE.txt.
Expected parse_source(const fs::path& source, const std::string& dims_key,
                      const std::string& spacing_key, const std::string& max_key) {
  const std::string text = slurp(source);
  const std::string sep = R"((?:\s*x\s*|\s+))";
  const std::string num = R"(([0-9.]+))";
  Expected e;
  std::smatch m;
  const std::regex dims_re(dims_key + R"(\s+(\d+))" + sep + R"((\d+))" + sep + R"((\d+))");
  EXPECT_TRUE(std::regex_search(text, m, dims_re)) << source << " states the dims";
  if (m.size() == 4) {
    for (int d = 0; d < 3; ++d) e.dims[d] = std::stoll(m[d + 1]);
  }
  const std::regex spacing_re(spacing_key + R"(\s+)" + num + sep + num + sep + num);
  EXPECT_TRUE(std::regex_search(text, m, spacing_re)) << source << " states the spacing";
  if (m.size() == 4) {
    for (int d = 0; d < 3; ++d) e.spacing[d] = std::stod(m[d + 1]);
  }
  const std::regex max_re(max_key + R"( 0 \.\. ([0-9.]+))");
  EXPECT_TRUE(std::regex_search(text, m, max_re)) << source << " states the value range";
  if (m.size() == 2) e.max = std::stod(m[1]);
  return e;
}

void expect_matches_source(const Volume& v, const VolumeInfo& info, const Expected& e,
                           double spacing_tolerance, double max_tolerance) {
  EXPECT_EQ(v.dims, e.dims) << "dims as SOURCE.txt states";
  EXPECT_LT((v.spacing - e.spacing).cwiseAbs().maxCoeff(), spacing_tolerance)
      << "spacing as SOURCE.txt states: " << v.spacing.transpose();
  EXPECT_NEAR(info.max, e.max, max_tolerance) << "intensity maximum as SOURCE.txt states";
  EXPECT_EQ(static_cast<int64_t>(v.data.size()), v.voxel_count()) << "one float per voxel";
  EXPECT_LT((v.direction.transpose() * v.direction - Eigen::Matrix3d::Identity()).norm(), 1e-6)
      << "direction is orthonormal";
}

TEST(VolumeData, ReadsAvmNiftiWithScaling) {
  ANGIOMESH_REQUIRE_SHARED_DATA(data);
  const fs::path dir = data / "prism-avm-ctdsa";
  const Expected e = parse_source(dir / "SOURCE.txt", "dim", "pixdim", "physical values");
  VolumeInfo info;
  const Volume v = read(dir / "AVM.nii.gz", {}, &info);
  expect_matches_source(v, info, e, 1e-4, 0.1);
  EXPECT_EQ(info.format, "nifti");
  EXPECT_EQ(info.pixel_type, "unsigned_char") << "SOURCE.txt: datatype uint8";
  // SOURCE.txt: brightest voxel ijk [83,146,9] = 563.2 (scl_slope 2.208627 applied).
  EXPECT_NEAR(v.at(83, 146, 9), 563.2, 0.1) << "voxel order is the file's, i fastest";
  // SOURCE.txt: RAS affine origin (-73.398, -69.694, -64.11) -> LPS (73.398, 69.694, -64.11).
  EXPECT_LT((v.origin - Eigen::Vector3d(73.398, 69.694, -64.11)).norm(), 1e-2)
      << "origin in LPS: " << v.origin.transpose();
  EXPECT_LT((v.direction - Eigen::Vector3d(-1, -1, 1).asDiagonal().toDenseMatrix()).norm(), 1e-6)
      << "RAS diagonal affine is diag(-1,-1,1) in LPS";
}

TEST(VolumeData, ReadsAortaMetaImage) {
  ANGIOMESH_REQUIRE_SHARED_DATA(data);
  const fs::path dir = data / "vmtk-aorta-mra";
  const std::string max_key = R"(MET_FLOAT \(float32\), values)";
  const Expected e = parse_source(dir / "SOURCE.txt", "DimSize", "ElementSpacing", max_key);
  VolumeInfo info;
  const Volume v = read(dir / "aorta.mha", {}, &info);
  expect_matches_source(v, info, e, 1e-5, 0.1);
  EXPECT_EQ(info.pixel_type, "float") << "SOURCE.txt: MET_FLOAT";
  // SOURCE.txt: Offset -156.445 -24.6094 0 ; TransformMatrix -1 0 0 0 -1 0 0 0 1.
  EXPECT_LT((v.origin - Eigen::Vector3d(-156.445, -24.6094, 0)).norm(), 1e-3) << "Offset";
  EXPECT_LT((v.direction - Eigen::Vector3d(-1, -1, 1).asDiagonal().toDenseMatrix()).norm(), 1e-6)
      << "TransformMatrix";
  // SOURCE.txt: intensities at VMTK's seeds (71,213,16), (58,78,22), (96,78,21).
  EXPECT_NEAR(v.at(71, 213, 16), 1682.5, 0.1) << "source seed intensity";
  EXPECT_NEAR(v.at(58, 78, 22), 1760.7, 0.1) << "first target intensity";
  EXPECT_NEAR(v.at(96, 78, 21), 1755.8, 0.1) << "second target intensity";
}

TEST(VolumeData, ReadsCarotidLegacyVtk) {
  ANGIOMESH_REQUIRE_SHARED_DATA(data);
  const fs::path dir = data / "vtk-carotid-pcmra";
  const Expected e = parse_source(dir / "SOURCE.txt", "DIMENSIONS", "SPACING", "float32");
  VolumeInfo info;
  const Volume v = read(dir / "carotid.vtk", {}, &info);
  expect_matches_source(v, info, e, 1e-9, 0.01);
  EXPECT_EQ(info.format, "vtk");
  // SOURCE.txt: ORIGIN 100 80 1.
  EXPECT_LT((v.origin - Eigen::Vector3d(100, 80, 1)).norm(), 1e-9) << "ORIGIN";
}

TEST(VolumeData, NormalizesRealVolumesIntoUnitRange) {
  ANGIOMESH_REQUIRE_SHARED_DATA(data);
  for (const char* file : {"prism-avm-ctdsa/AVM.nii.gz", "vmtk-aorta-mra/aorta.mha"}) {
    Volume v = read(data / file);
    const NormalizeResult r = normalize(v);
    EXPECT_LT(r.low, r.high) << file << ": a window of positive width";
    const auto [lo, hi] = std::minmax_element(v.data.begin(), v.data.end());
    EXPECT_EQ(*lo, 0.0f) << file << ": normalised minimum is 0";
    EXPECT_EQ(*hi, 1.0f) << file << ": normalised maximum is 1 (the top 0.5 % clamps)";
  }
}

TEST(VolumeData, RefusesAvmOverASmallVoxelLimit) {
  ANGIOMESH_REQUIRE_SHARED_DATA(data);
  ReadOptions small;
  small.max_voxels = 1'000'000;  // AVM has 16.6 M
  EXPECT_THROW(read(data / "prism-avm-ctdsa/AVM.nii.gz", small), ResourceExhausted)
      << "the gzip's header dims are refused before inflating";
}

}  // namespace
}  // namespace angiomesh::volume
