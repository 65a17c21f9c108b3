// Stage 1 (volume): readers, writers, raw voxels and normalisation. Every file a test reads is
// written by the test itself (through write() or byte by byte), so the suite needs no data folder.
#include "angiomesh/util/error.h"
#include "angiomesh/volume/dicom_writer.h"
#include "angiomesh/volume/io.h"
#include "support/test_support.h"

#include <gtest/gtest.h>
#include <zlib.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>
#include <numeric>
#include <random>

namespace angiomesh::volume {
namespace {

namespace fs = std::filesystem;
using angiomesh::testing::TempDir;

// --- helpers ------------------------------------------------------------------------------------

Eigen::Matrix3d oblique_direction() {
  return (Eigen::AngleAxisd(0.5, Eigen::Vector3d::UnitZ()) *
          Eigen::AngleAxisd(0.3, Eigen::Vector3d::UnitX()))
      .toRotationMatrix();
}

// A volume with a non-trivial frame and intensity i + 10 j + 100 k + 0.25.
Volume ramp_volume(std::array<int64_t, 3> dims = {7, 5, 4}) {
  Volume v;
  v.dims = dims;
  v.spacing = Eigen::Vector3d(0.7, 0.9, 1.6);
  v.origin = Eigen::Vector3d(-12.5, 30.25, 4.0);
  v.direction = oblique_direction();
  v.data.resize(static_cast<size_t>(v.voxel_count()));
  for (int64_t k = 0; k < dims[2]; ++k)
    for (int64_t j = 0; j < dims[1]; ++j)
      for (int64_t i = 0; i < dims[0]; ++i)
        v.at(i, j, k) = static_cast<float>(i + 10 * j + 100 * k) + 0.25f;
  return v;
}

void write_bytes(const fs::path& path, const std::string& bytes) {
  std::ofstream out(path, std::ios::binary);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}

template <class T>
void put(std::string& bytes, size_t offset, T value) {
  std::memcpy(bytes.data() + offset, &value, sizeof(T));
}

// A 352-byte single-file NIfTI-1 header (348 + 4 extension bytes), little endian, sform_code 1
// with an axis-aligned RAS affine diag(pixdim) + offset.
struct Nifti1 {
  std::array<int16_t, 3> dims{4, 3, 2};
  int16_t datatype = 2;  // uint8
  int16_t bitpix = 8;
  std::array<float, 3> pixdim{1, 1, 1};
  std::array<float, 3> offset{0, 0, 0};
  float slope = 1, inter = 0;
  std::string magic = std::string("n+1\0", 4);
  int32_t sizeof_hdr = 348;

  std::string header() const {
    std::string h(352, '\0');
    put<int32_t>(h, 0, sizeof_hdr);
    put<int16_t>(h, 40, 3);
    for (int d = 0; d < 3; ++d) put<int16_t>(h, 42 + 2 * d, dims[d]);
    for (int d = 3; d < 7; ++d) put<int16_t>(h, 42 + 2 * d, 1);
    put<int16_t>(h, 70, datatype);
    put<int16_t>(h, 72, bitpix);
    put<float>(h, 76, 1.0f);  // qfac
    for (int d = 0; d < 3; ++d) put<float>(h, 80 + 4 * d, pixdim[d]);
    put<float>(h, 108, 352.0f);  // vox_offset
    put<float>(h, 112, slope);
    put<float>(h, 116, inter);
    h[123] = 2;               // xyzt_units: mm
    put<int16_t>(h, 252, 0);  // qform_code
    put<int16_t>(h, 254, 1);  // sform_code: scanner
    for (int r = 0; r < 3; ++r) {
      for (int c = 0; c < 3; ++c) put<float>(h, 280 + 16 * r + 4 * c, r == c ? pixdim[r] : 0.0f);
      put<float>(h, 280 + 16 * r + 12, offset[r]);
    }
    std::memcpy(h.data() + 344, magic.data(), 4);
    return h;
  }
  int64_t voxels() const { return int64_t{dims[0]} * dims[1] * dims[2]; }
};

void write_gzip(const fs::path& path, const std::string& head, int64_t zero_bytes) {
  gzFile gz = gzopen(path.c_str(), "wb1");
  ASSERT_NE(gz, nullptr);
  gzwrite(gz, head.data(), static_cast<unsigned>(head.size()));
  const std::string zeros(size_t{1} << 20, '\0');
  for (int64_t left = zero_bytes; left > 0;) {
    const auto n =
        static_cast<unsigned>(std::min<int64_t>(left, static_cast<int64_t>(zeros.size())));
    gzwrite(gz, zeros.data(), n);
    left -= n;
  }
  gzclose(gz);
}

// Runs f, expects an exception of type E, returns its message (empty and a failure otherwise).
template <class E, class F>
std::string error_of(F&& f) {
  try {
    f();
  } catch (const E& e) {
    EXPECT_EQ(std::string(e.stage()), "volume") << "errors of stage 1 name the stage 'volume'";
    return e.what();
  } catch (const std::exception& e) {
    ADD_FAILURE() << "expected another exception type, got: " << e.what();
    return {};
  }
  ADD_FAILURE() << "expected an exception, none was thrown";
  return {};
}

#define EXPECT_CONTAINS(text, part) \
  EXPECT_NE(std::string(text).find(part), std::string::npos) << "message: " << (text)

void expect_same_frame(const Volume& a, const Volume& b, double tolerance, const char* format) {
  EXPECT_EQ(a.dims, b.dims) << format << ": dims survive the round trip";
  EXPECT_TRUE(a.spacing.isApprox(b.spacing, tolerance)) << format << ": spacing survives";
  EXPECT_LT((a.origin - b.origin).norm(), tolerance * 10) << format << ": origin survives";
  EXPECT_LT((a.direction - b.direction).cwiseAbs().maxCoeff(), tolerance)
      << format << ": direction survives";
}

void expect_round_trip(const std::string& name, double tolerance) {
  TempDir dir;
  const Volume v = ramp_volume();
  write(v, dir / name);
  VolumeInfo info;
  const Volume r = read(dir / name, {}, &info);
  expect_same_frame(v, r, tolerance, name.c_str());
  EXPECT_EQ(r.data, v.data) << name << ": float intensities survive exactly";
  EXPECT_EQ(info.pixel_type, "float") << name << ": written as float";
  EXPECT_FLOAT_EQ(info.max, v.data.back()) << name << ": info reports the intensity maximum";
}

// --- round trips and frames ---------------------------------------------------------------------

TEST(VolumeIo, RoundTripsNifti) {
  expect_round_trip("v.nii", 1e-5);
}
TEST(VolumeIo, RoundTripsCompressedNifti) {
  expect_round_trip("v.nii.gz", 1e-5);
}
TEST(VolumeIo, RoundTripsNrrd) {
  expect_round_trip("v.nrrd", 1e-9);
}
TEST(VolumeIo, RoundTripsDetachedNrrd) {
  expect_round_trip("v.nhdr", 1e-9);
}
TEST(VolumeIo, RoundTripsMetaImage) {
  expect_round_trip("v.mha", 1e-9);
}
TEST(VolumeIo, RoundTripsDetachedMetaImage) {
  expect_round_trip("v.mhd", 1e-9);
}

TEST(VolumeIo, ReportsFormatNames) {
  TempDir dir;
  const Volume v = ramp_volume();
  for (const auto& [name, format] : std::vector<std::pair<std::string, std::string>>{
           {"a.nii.gz", "nifti"}, {"a.nrrd", "nrrd"}, {"a.mha", "metaimage"}}) {
    write(v, dir / name);
    VolumeInfo info;
    read(dir / name, {}, &info);
    EXPECT_EQ(info.format, format) << name << " is reported as " << format;
    EXPECT_GT(info.file_bytes, 0) << name << ": file size is reported";
  }
}

TEST(VolumeIo, VoxelAndPhysicalTransformsAreInverse) {
  const Volume v = ramp_volume();
  const Eigen::Vector3d ijk(2.5, 1.0, 3.25);
  const Eigen::Vector3d p = v.to_physical(ijk);
  EXPECT_LT((v.to_voxel(p) - ijk).norm(), 1e-12) << "to_voxel inverts to_physical";
  const Eigen::Vector3d expected = v.origin + v.direction * v.spacing.cwiseProduct(ijk);
  EXPECT_LT((p - expected).norm(), 1e-12) << "p = origin + D diag(spacing) ijk";
  EXPECT_NEAR((v.to_physical({1, 0, 0}) - v.to_physical({0, 0, 0})).norm(), v.spacing[0], 1e-12)
      << "one step along i moves spacing[0] mm";
}

TEST(VolumeIo, ReadsNiftiSformAsLpsFrame) {
  TempDir dir;
  Nifti1 n;
  n.pixdim = {0.5f, 0.75f, 2.0f};
  n.offset = {10.0f, -20.0f, 30.0f};  // RAS
  write_bytes(dir / "ras.nii", n.header() + std::string(static_cast<size_t>(n.voxels()), '\1'));
  const Volume v = read(dir / "ras.nii");
  // RAS (x, y, z) is LPS (-x, -y, z): voxel (1,2,3) at RAS (10.5, -18.5, 36) is LPS (-10.5, 18.5,
  // 36).
  const Eigen::Vector3d p = v.to_physical({1, 2, 3});
  EXPECT_LT((p - Eigen::Vector3d(-10.5, 18.5, 36.0)).norm(), 1e-5)
      << "the sform maps voxels to ITK's LPS frame, got " << p.transpose();
  EXPECT_TRUE(v.spacing.isApprox(Eigen::Vector3d(0.5, 0.75, 2.0), 1e-6)) << "spacing = pixdim";
}

TEST(VolumeIo, ScalesNiftiBySlopeAndIntercept) {
  TempDir dir;
  Nifti1 n;
  n.slope = 2.5f;
  n.inter = -10.0f;
  std::string data;
  for (int64_t v = 0; v < n.voxels(); ++v) data.push_back(static_cast<char>(v * 10));
  write_bytes(dir / "scaled.nii", n.header() + data);
  VolumeInfo info;
  const Volume v = read(dir / "scaled.nii", {}, &info);
  ASSERT_EQ(v.voxel_count(), n.voxels());
  for (int64_t i = 0; i < n.voxels(); ++i) {
    EXPECT_FLOAT_EQ(v.data[i], 2.5f * static_cast<float>(i * 10) - 10.0f)
        << "voxel " << i << " = scl_slope * stored + scl_inter";
  }
  EXPECT_EQ(info.pixel_type, "unsigned_char") << "pixel_type is the on-disk type";
  EXPECT_FLOAT_EQ(info.max, 2.5f * 230 - 10) << "the range is reported after scaling";
}

TEST(VolumeIo, ReadsNifti2WithScaling) {
  TempDir dir;
  std::string h(544, '\0');  // 540-byte NIfTI-2 header + 4 extension bytes
  put<int32_t>(h, 0, 540);
  std::memcpy(h.data() + 4, "n+2\0\r\n\032\n", 8);
  put<int16_t>(h, 12, 4);  // int16
  put<int16_t>(h, 14, 16);
  const std::array<int64_t, 8> dim = {3, 3, 2, 2, 1, 1, 1, 1};
  for (int d = 0; d < 8; ++d) put<int64_t>(h, 16 + 8 * d, dim[d]);
  const std::array<double, 4> pixdim = {1, 0.25, 0.5, 3};
  for (int d = 0; d < 4; ++d) put<double>(h, 104 + 8 * d, pixdim[d]);
  put<int64_t>(h, 168, 544);  // vox_offset
  put<double>(h, 176, 0.5);   // scl_slope
  put<double>(h, 184, 100);   // scl_inter
  put<int32_t>(h, 348, 1);    // sform_code
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) put<double>(h, 400 + 32 * r + 8 * c, r == c ? pixdim[r + 1] : 0);
    put<double>(h, 400 + 32 * r + 24, 5.0 * (r + 1));  // RAS offset (5, 10, 15)
  }
  put<int32_t>(h, 500, 2);  // xyzt_units: mm
  std::string data;
  for (int16_t v = -6; v < 6; ++v) data.append(reinterpret_cast<const char*>(&v), 2);
  write_bytes(dir / "v2.nii", h + data);
  VolumeInfo info;
  const Volume v = read(dir / "v2.nii", {}, &info);
  EXPECT_EQ(v.dims, (std::array<int64_t, 3>{3, 2, 2})) << "NIfTI-2 int64 dims";
  EXPECT_TRUE(v.spacing.isApprox(Eigen::Vector3d(0.25, 0.5, 3))) << "NIfTI-2 double pixdim";
  EXPECT_LT((v.origin - Eigen::Vector3d(-5, -10, 15)).norm(), 1e-9) << "sform offset in LPS";
  for (int n = 0; n < 12; ++n) {
    EXPECT_DOUBLE_EQ(v.data[n], 0.5 * (n - 6) + 100) << "voxel " << n << " scaled by slope/inter";
  }
  EXPECT_EQ(info.pixel_type, "short");
}

TEST(VolumeIo, ReadsLegacyVtkStructuredPoints) {
  TempDir dir;
  std::string text =
      "# vtk DataFile Version 3.0\nsmall test\nASCII\nDATASET STRUCTURED_POINTS\n"
      "DIMENSIONS 3 2 2\nSPACING 0.5 1.5 2\nORIGIN 1 2 3\nPOINT_DATA 12\n"
      "SCALARS intensity float 1\nLOOKUP_TABLE default\n";
  for (int n = 0; n < 12; ++n) text += std::to_string(n * 3) + (n % 6 == 5 ? "\n" : " ");
  write_bytes(dir / "small.vtk", text);
  VolumeInfo info;
  const Volume v = read(dir / "small.vtk", {}, &info);
  EXPECT_EQ(v.dims, (std::array<int64_t, 3>{3, 2, 2})) << "DIMENSIONS become dims";
  EXPECT_TRUE(v.spacing.isApprox(Eigen::Vector3d(0.5, 1.5, 2))) << "SPACING becomes spacing";
  EXPECT_TRUE(v.origin.isApprox(Eigen::Vector3d(1, 2, 3))) << "ORIGIN becomes origin";
  EXPECT_FLOAT_EQ(v.at(1, 1, 1), 3.0f * (1 + 3 * 1 + 6 * 1)) << "voxels are i fastest";
  EXPECT_EQ(info.format, "vtk");
}

// --- malformed files ----------------------------------------------------------------------------

TEST(VolumeIo, RejectsUnknownExtension) {
  TempDir dir;
  write_bytes(dir / "volume.xyz", "whatever");
  EXPECT_CONTAINS(error_of<InvalidInput>([&] { read(dir / "volume.xyz"); }),
                  "unknown volume format");
}

TEST(VolumeIo, RejectsMissingFile) {
  TempDir dir;
  EXPECT_CONTAINS(error_of<InvalidInput>([&] { read(dir / "absent.nii"); }), "does not exist");
}

TEST(VolumeIo, RejectsBadMagic) {
  TempDir dir;
  const std::string junk(600, '\x7f');
  for (const char* name : {"junk.nii", "junk.nrrd", "junk.mha", "junk.vtk"}) {
    write_bytes(dir / name, junk);
    EXPECT_CONTAINS(error_of<InvalidInput>([&] { read(dir / name); }), "bad magic");
  }
  Nifti1 analyze;
  analyze.magic = std::string("\0\0\0\0", 4);
  write_bytes(dir / "analyze.nii", analyze.header() + std::string(24, '\0'));
  EXPECT_CONTAINS(error_of<InvalidInput>([&] { read(dir / "analyze.nii"); }), "magic");
  write_bytes(dir / "plain.nii.gz", analyze.header());
  EXPECT_CONTAINS(error_of<InvalidInput>([&] { read(dir / "plain.nii.gz"); }), "gzip signature");
}

TEST(VolumeIo, RejectsTruncatedNifti) {
  TempDir dir;
  Nifti1 n;
  n.dims = {10, 10, 10};
  n.datatype = 16;  // float32: 4000 data bytes
  n.bitpix = 32;
  write_bytes(dir / "short.nii", n.header() + std::string(1999, '\0'));
  const std::string m = error_of<InvalidInput>([&] { read(dir / "short.nii"); });
  EXPECT_CONTAINS(m, "truncated");
  EXPECT_CONTAINS(m, "4000");  // names the declared data size
  write_bytes(dir / "header_only.nii", n.header().substr(0, 200));
  EXPECT_CONTAINS(error_of<InvalidInput>([&] { read(dir / "header_only.nii"); }),
                  "truncated NIfTI header");
  write_gzip(dir / "short.nii.gz", n.header() + std::string(1000, '\0'), 0);
  EXPECT_CONTAINS(error_of<InvalidInput>([&] { read(dir / "short.nii.gz"); }), "truncated");
}

TEST(VolumeIo, RejectsTruncatedMetaImage) {
  TempDir dir;
  write(ramp_volume(), dir / "v.mha");
  const auto size = fs::file_size(dir / "v.mha");
  fs::resize_file(dir / "v.mha", size - 100);
  EXPECT_CONTAINS(error_of<InvalidInput>([&] { read(dir / "v.mha"); }), "truncated");
}

TEST(VolumeIo, RejectsTruncatedNrrdAndVtk) {
  TempDir dir;
  write(ramp_volume(), dir / "v.nrrd");
  fs::resize_file(dir / "v.nrrd", fs::file_size(dir / "v.nrrd") - 8);
  EXPECT_CONTAINS(error_of<InvalidInput>([&] { read(dir / "v.nrrd"); }), "truncated");
  std::string vtk =
      "# vtk DataFile Version 3.0\nt\nBINARY\nDATASET STRUCTURED_POINTS\nDIMENSIONS 4 4 4\n"
      "SPACING 1 1 1\nORIGIN 0 0 0\nPOINT_DATA 64\nSCALARS s float 1\nLOOKUP_TABLE default\n";
  write_bytes(dir / "short.vtk", vtk + std::string(100, '\0'));  // 256 bytes declared
  EXPECT_CONTAINS(error_of<InvalidInput>([&] { read(dir / "short.vtk"); }), "truncated");
}

TEST(VolumeIo, RejectsMhdWhoseRawSizeDiffersFromDims) {
  TempDir dir;
  const std::string header =
      "ObjectType = Image\nNDims = 3\nDimSize = 4 4 4\nElementSpacing = 1 1 1\n"
      "ElementType = MET_SHORT\nElementDataFile = v.raw\n";
  write_bytes(dir / "v.mhd", header);
  write_bytes(dir / "v.raw", std::string(130, '\0'));  // 4*4*4*2 = 128 expected
  std::string m = error_of<InvalidInput>([&] { read(dir / "v.mhd"); });
  EXPECT_CONTAINS(m, "dims x type != bytes");
  EXPECT_CONTAINS(m, "128");
  write_bytes(dir / "v.raw", std::string(100, '\0'));
  EXPECT_CONTAINS(error_of<InvalidInput>([&] { read(dir / "v.mhd"); }), "truncated");
  fs::remove(dir / "v.raw");
  EXPECT_CONTAINS(error_of<InvalidInput>([&] { read(dir / "v.mhd"); }), "missing");
  write_bytes(dir / "v.raw", std::string(128, '\0'));
  EXPECT_EQ(read(dir / "v.mhd").voxel_count(), 64) << "the exact size is accepted";
}

TEST(VolumeIo, RejectsZeroNegativeAndNanSpacing) {
  TempDir dir;
  for (const float bad : {0.0f, -1.0f, std::numeric_limits<float>::quiet_NaN()}) {
    Nifti1 n;
    n.pixdim = {1.0f, bad, 1.0f};
    write_bytes(dir / "s.nii", n.header() + std::string(static_cast<size_t>(n.voxels()), '\0'));
    EXPECT_CONTAINS(error_of<InvalidInput>([&] { read(dir / "s.nii"); }), "spacing along axis 1");
  }
  for (const char* bad : {"0", "-2", "nan"}) {
    const std::string header = std::string("ObjectType = Image\nNDims = 3\nDimSize = 2 2 2\n") +
                               "ElementSpacing = 1 " + bad + " 1\nElementType = MET_UCHAR\n" +
                               "ElementDataFile = LOCAL\n";
    write_bytes(dir / "s.mha", header + std::string(8, '\0'));
    EXPECT_CONTAINS(error_of<InvalidInput>([&] { read(dir / "s.mha"); }), "spacing");
    const std::string nrrd = std::string("NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\n") +
                             "spacings: 1 1 " + bad + "\nencoding: raw\n\n";
    write_bytes(dir / "s.nrrd", nrrd + std::string(8, '\0'));
    if (std::string(bad) != "nan") {  // NaN spacing means "no spacing" in NRRD
      EXPECT_CONTAINS(error_of<InvalidInput>([&] { read(dir / "s.nrrd"); }), "spacing");
    }
    const std::string vtk = std::string("# vtk DataFile Version 3.0\nt\nASCII\n") +
                            "DATASET STRUCTURED_POINTS\nDIMENSIONS 2 2 2\nSPACING 1 " + bad +
                            " 1\nORIGIN 0 0 0\nPOINT_DATA 8\nSCALARS s float 1\n"
                            "LOOKUP_TABLE default\n0 0 0 0 0 0 0 0\n";
    write_bytes(dir / "s.vtk", vtk);
    EXPECT_CONTAINS(error_of<InvalidInput>([&] { read(dir / "s.vtk"); }), "spacing");
  }
}

TEST(VolumeIo, RejectsNonFiniteIntensitiesByDefault) {
  TempDir dir;
  Volume v = ramp_volume();
  v.at(1, 2, 3) = std::numeric_limits<float>::quiet_NaN();
  v.at(4, 0, 0) = std::numeric_limits<float>::infinity();
  for (const char* name : {"nan.nii", "nan.mha"}) {
    write(v, dir / name);
    const std::string m = error_of<InvalidInput>([&] { read(dir / name); });
    EXPECT_CONTAINS(m, "2 of 140 voxels are NaN or Inf");
    EXPECT_CONTAINS(m, "first at voxel 4,0,0");
  }
}

TEST(VolumeIo, ReplacesNonFiniteIntensitiesByMinimumWhenAsked) {
  TempDir dir;
  Volume v = ramp_volume();
  v.at(1, 2, 3) = std::numeric_limits<float>::quiet_NaN();
  v.at(4, 0, 0) = -std::numeric_limits<float>::infinity();
  write(v, dir / "nan.nrrd");
  ReadOptions options;
  options.non_finite = NonFinitePolicy::kReplaceWithMinimum;
  VolumeInfo info;
  const Volume r = read(dir / "nan.nrrd", options, &info);
  EXPECT_FLOAT_EQ(r.at(1, 2, 3), 0.25f) << "NaN becomes the finite minimum";
  EXPECT_FLOAT_EQ(r.at(4, 0, 0), 0.25f) << "-Inf becomes the finite minimum";
  EXPECT_FLOAT_EQ(r.at(2, 0, 0), 2.25f) << "finite voxels are untouched";
  EXPECT_FLOAT_EQ(info.min, 0.25f) << "the reported range is finite";
}

TEST(VolumeIo, RefusesDimsOverMaxVoxels) {
  TempDir dir;
  write(ramp_volume(), dir / "v.nii.gz");
  write(ramp_volume(), dir / "v.mha");
  ReadOptions small;
  small.max_voxels = 100;  // the ramp has 140
  for (const char* name : {"v.nii.gz", "v.mha"}) {
    EXPECT_CONTAINS(error_of<ResourceExhausted>([&] { read(dir / name, small); }),
                    "exceed the limit");
  }
  // A header declaring 30000^3 float voxels with no data: refused on the header, nothing allocated.
  Nifti1 huge;
  huge.dims = {30000, 30000, 30000};
  huge.datatype = 16;
  huge.bitpix = 32;
  write_bytes(dir / "huge.nii", huge.header());
  EXPECT_CONTAINS(error_of<ResourceExhausted>([&] { read(dir / "huge.nii"); }), "max_voxels");
  write_gzip(dir / "huge.nii.gz", huge.header(), 0);
  EXPECT_CONTAINS(error_of<ResourceExhausted>([&] { read(dir / "huge.nii.gz"); }), "max_voxels");
}

TEST(VolumeIo, RefusesGzipThatInflatesPastItsHeader) {
  TempDir dir;
  Nifti1 n;  // declares 4x3x2 uint8 = 24 bytes, then 64 MiB of zeros (~64 KiB compressed)
  write_gzip(dir / "bomb.nii.gz", n.header(), int64_t{64} << 20);
  ASSERT_LT(fs::file_size(dir / "bomb.nii.gz"), 1u << 20) << "the bomb is small on disk";
  const auto start = std::chrono::steady_clock::now();
  const std::string m = error_of<InvalidInput>([&] { read(dir / "bomb.nii.gz"); });
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  EXPECT_CONTAINS(m, "inflates past its header");
  EXPECT_LT(seconds, 2.0) << "inflation stops soon after the declared size";
}

TEST(VolumeIo, RejectsEmptyFolderAndFolderWithoutDicom) {
  TempDir dir;
  fs::create_directory(dir / "empty");
  EXPECT_CONTAINS(error_of<InvalidInput>([&] { read(dir / "empty"); }), "is empty");
  fs::create_directory(dir / "notes");
  write_bytes(dir / "notes" / "readme.txt", "not an image\n");
  EXPECT_CONTAINS(error_of<InvalidInput>([&] { read(dir / "notes"); }), "no DICOM");
}

// --- DICOM --------------------------------------------------------------------------------------

Volume integer_volume(std::array<int64_t, 3> dims, double z0 = 0) {
  Volume v = ramp_volume(dims);
  for (float& x : v.data) x = std::floor(x);  // DICOM slices are int16
  v.origin = Eigen::Vector3d(5, -7, z0);
  return v;
}

TEST(VolumeDicom, ReadsSeriesWithItsFrame) {
  TempDir dir;
  const Volume v = integer_volume({8, 6, 5});
  write_dicom_series(v, dir / "ct");
  VolumeInfo info;
  const Volume r = read(dir / "ct", {}, &info);
  expect_same_frame(v, r, 1e-4, "DICOM");
  EXPECT_EQ(r.data, v.data) << "slices are stacked in position order, i fastest";
  EXPECT_EQ(info.format, "dicom");
  EXPECT_FALSE(info.series_uid.empty()) << "the series UID is reported";
}

TEST(VolumeDicom, SelectsSeriesBySliceCountOrUid) {
  TempDir dir;
  DicomSeriesOptions a;
  a.series_uid = "1.2.826.0.1.3680043.2.1125.1";
  a.file_prefix = "a";
  DicomSeriesOptions b;
  b.series_uid = "1.2.826.0.1.3680043.2.1125.2";
  b.file_prefix = "b";
  write_dicom_series(integer_volume({6, 6, 4}), dir / "mixed", a);
  write_dicom_series(integer_volume({5, 5, 2}), dir / "mixed", b);
  VolumeInfo info;
  EXPECT_EQ(read(dir / "mixed", {}, &info).dims[2], 4) << "default: the series with most slices";
  EXPECT_EQ(info.series_uid, a.series_uid);
  ReadOptions pick;
  pick.dicom_series_uid = b.series_uid;
  EXPECT_EQ(read(dir / "mixed", pick).dims, (std::array<int64_t, 3>{5, 5, 2}))
      << "a series chosen by UID";
  pick.dicom_series_uid = "1.2.3.4";
  EXPECT_CONTAINS(error_of<InvalidInput>([&] { read(dir / "mixed", pick); }),
                  "no series '1.2.3.4'");
}

TEST(VolumeDicom, RejectsSeriesWithInconsistentSlices) {
  TempDir dir;
  DicomSeriesOptions first;
  first.series_uid = "1.2.826.0.1.3680043.2.1125.7";
  first.file_prefix = "a";
  DicomSeriesOptions second = first;
  second.file_prefix = "b";
  // Same series, two slice sizes at different positions.
  write_dicom_series(integer_volume({8, 8, 3}, 0.0), dir / "sizes", first);
  write_dicom_series(integer_volume({6, 6, 2}, 10.0), dir / "sizes", second);
  EXPECT_CONTAINS(error_of<InvalidInput>([&] { read(dir / "sizes"); }), "inconsistent slices");
  // Same series and size, but a gap: positions 0, 1.6, 3.2 and then 20.
  write_dicom_series(integer_volume({8, 8, 3}, 0.0), dir / "gap", first);
  write_dicom_series(integer_volume({8, 8, 1}, 20.0), dir / "gap", second);
  EXPECT_CONTAINS(error_of<InvalidInput>([&] { read(dir / "gap"); }), "non-uniform slice spacing");
}

// --- raw voxels ---------------------------------------------------------------------------------

TEST(VolumeRaw, DecodesBigEndianInt16) {
  RawHeader h;
  h.dims = {2, 2, 1};
  h.spacing = Eigen::Vector3d(0.5, 0.5, 2);
  h.type = ScalarType::kInt16;
  h.byte_order = ByteOrder::kBig;
  const std::vector<int16_t> values = {-300, 0, 1, 32000};
  std::vector<std::byte> bytes;
  for (int16_t v : values) {
    const auto u = static_cast<uint16_t>(v);
    bytes.push_back(static_cast<std::byte>(u >> 8));
    bytes.push_back(static_cast<std::byte>(u & 0xff));
  }
  const Volume v = from_raw(h, bytes);
  for (size_t n = 0; n < values.size(); ++n) {
    EXPECT_FLOAT_EQ(v.data[n], values[n]) << "big-endian int16 voxel " << n << " decoded";
  }
  EXPECT_EQ(scalar_size(ScalarType::kFloat64), 8u);
  EXPECT_EQ(scalar_size(ScalarType::kUint16), 2u);
}

TEST(VolumeRaw, DecodesLittleEndianFloat) {
  RawHeader h;
  h.dims = {3, 1, 1};
  const std::vector<float> values = {1.5f, -2.25f, 1e6f};
  std::vector<std::byte> bytes(12);
  std::memcpy(bytes.data(), values.data(), 12);  // this machine is little endian
  EXPECT_EQ(from_raw(h, bytes).data, values) << "float32 little endian decoded exactly";
}

TEST(VolumeRaw, RejectsWrongByteCountAndBadHeaders) {
  RawHeader h;
  h.dims = {4, 4, 4};
  h.type = ScalarType::kUint16;
  const std::vector<std::byte> bytes(127);
  EXPECT_CONTAINS(error_of<InvalidInput>([&] { from_raw(h, bytes); }), "needs 128 bytes, got 127");
  const std::vector<std::byte> ok(128);
  RawHeader zero = h;
  zero.dims[1] = 0;
  EXPECT_CONTAINS(error_of<InvalidInput>([&] { from_raw(zero, ok); }), "dimension 1 is 0");
  RawHeader nan = h;
  nan.spacing[2] = std::nan("");
  EXPECT_CONTAINS(error_of<InvalidInput>([&] { from_raw(nan, ok); }), "spacing along axis 2");
  RawHeader skew = h;
  skew.direction(0, 1) = 0.5;
  EXPECT_CONTAINS(error_of<InvalidInput>([&] { from_raw(skew, ok); }), "not orthonormal");
  ReadOptions small;
  small.max_voxels = 10;
  EXPECT_CONTAINS(error_of<ResourceExhausted>([&] { from_raw(h, ok, small); }), "max_voxels");
  EXPECT_EQ(from_raw(h, ok).voxel_count(), 64) << "the good header decodes";
}

TEST(VolumeRaw, AppliesNonFinitePolicy) {
  RawHeader h;
  h.dims = {2, 1, 1};
  const std::vector<float> values = {std::nanf(""), 3.0f};
  std::vector<std::byte> bytes(8);
  std::memcpy(bytes.data(), values.data(), 8);
  EXPECT_CONTAINS(error_of<InvalidInput>([&] { from_raw(h, bytes); }), "NaN or Inf");
  ReadOptions replace;
  replace.non_finite = NonFinitePolicy::kReplaceWithMinimum;
  EXPECT_FLOAT_EQ(from_raw(h, bytes, replace).data[0], 3.0f) << "NaN replaced by the minimum";
}

// --- normalisation ------------------------------------------------------------------------------

Volume values_volume(std::vector<float> values) {
  Volume v;
  v.dims = {static_cast<int64_t>(values.size()), 1, 1};
  v.data = std::move(values);
  return v;
}

TEST(VolumeNormalize, MapsPercentileWindowToUnitRange) {
  std::vector<float> ramp(1000);
  std::iota(ramp.begin(), ramp.end(), 0.0f);
  Volume v = values_volume(ramp);
  const NormalizeResult r = normalize(v);
  // numpy.percentile(arange(1000), [0.5, 99.5]) = [4.995, 994.005]
  EXPECT_NEAR(r.low, 4.995, 1e-9) << "0.5th percentile, linear interpolation";
  EXPECT_NEAR(r.high, 994.005, 1e-9) << "99.5th percentile";
  EXPECT_FLOAT_EQ(v.data[0], 0.0f) << "below the window clamps to 0";
  EXPECT_FLOAT_EQ(v.data[999], 1.0f) << "above the window clamps to 1";
  EXPECT_NEAR(v.data[500], (500 - 4.995) / (994.005 - 4.995), 1e-6) << "linear inside";
}

TEST(VolumeNormalize, PercentilesMatchSortingOnRandomData) {
  std::mt19937 rng(7);
  std::normal_distribution<float> normal(100.0f, 30.0f);
  std::vector<float> values(200000);
  for (auto& x : values) x = std::round(normal(rng) * 4) / 4;   // many duplicates
  for (size_t n = 0; n < values.size(); n += 3) values[n] = 0;  // a dominant background
  std::vector<float> sorted = values;
  std::sort(sorted.begin(), sorted.end());
  auto pct = [&](double q) {
    const double rank = q / 100 * (sorted.size() - 1);
    const auto r0 = static_cast<size_t>(rank);
    return sorted[r0] + (rank - r0) * (sorted[std::min(r0 + 1, sorted.size() - 1)] - sorted[r0]);
  };
  Volume v = values_volume(values);
  NormalizeOptions o;
  o.percentile_low = 40;
  o.percentile_high = 99.9;
  const NormalizeResult r = normalize(v, o);
  EXPECT_NEAR(r.low, pct(40), 1e-6) << "40th percentile equals the sorted reference";
  EXPECT_NEAR(r.high, pct(99.9), 1e-6) << "99.9th percentile equals the sorted reference";
}

TEST(VolumeNormalize, UsesExplicitWindow) {
  Volume v = values_volume({-100, 0, 50, 100, 400});
  NormalizeOptions o;
  o.window_low = 0;
  o.window_high = 200;
  const NormalizeResult r = normalize(v, o);
  EXPECT_EQ(r.low, 0);
  EXPECT_EQ(r.high, 200);
  EXPECT_EQ(v.data, (std::vector<float>{0, 0, 0.25f, 0.5f, 1}))
      << "window [0,200] -> [0,1], clamped";
}

TEST(VolumeNormalize, RejectsConstantAndEmptyImages) {
  Volume constant = values_volume(std::vector<float>(50, 7.0f));
  EXPECT_CONTAINS(error_of<InvalidInput>([&] { normalize(constant); }), "constant");
  Volume empty;
  EXPECT_CONTAINS(error_of<InvalidInput>([&] { normalize(empty); }), "empty");
}

TEST(VolumeNormalize, FallsBackToFullRangeWhenPercentilesCollapse) {
  std::vector<float> mostly_zero(1000, 0.0f);
  mostly_zero[10] = 50;
  mostly_zero[20] = 100;
  Volume v = values_volume(mostly_zero);
  const NormalizeResult r = normalize(v);
  EXPECT_EQ(r.low, 0) << "99.8 % background collapses the percentile window to [0, 0]";
  EXPECT_EQ(r.high, 100) << "the full range is used instead";
  EXPECT_FLOAT_EQ(v.data[10], 0.5f);
}

}  // namespace
}  // namespace angiomesh::volume
