// The ITK side of stage 1 (see itk_io.h for why it holds no Eigen). Headers are read with
// ImageIO::ReadImageInformation and checked before any voxel buffer of the declared size exists;
// voxels go through the ImageIO straight into the float result (float files) or through one
// buffer of the file's type, so the peak is the file-type buffer plus the float result.
#include "angiomesh/volume/itk_io.h"

#include "angiomesh/util/error.h"

#include <itkGDCMImageIO.h>
#include <itkGDCMSeriesFileNames.h>
#include <itkImage.h>
#include <itkImageFileWriter.h>
#include <itkMetaDataObject.h>
#include <itkMetaImageIO.h>
#include <itkNiftiImageIO.h>
#include <itkNrrdImageIO.h>
#include <itkVTKImageIO.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cmath>
#include <sstream>

namespace angiomesh::volume::detail {
namespace {

namespace fs = std::filesystem;
using Vec3 = std::array<double, 3>;

[[noreturn]] void invalid(const std::string& message) {
  throw InvalidInput(kStage, message);
}

double dot(const Vec3& a, const Vec3& b) {
  return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

// ITK's descriptions carry newlines and long file/line prefixes; keep one trimmed line.
std::string itk_message(const itk::ExceptionObject& e) {
  std::string text = e.GetDescription() ? e.GetDescription() : "";
  std::replace(text.begin(), text.end(), '\n', ' ');
  std::replace(text.begin(), text.end(), '\r', ' ');
  const auto first = text.find_first_not_of(' ');
  const auto last = text.find_last_not_of(' ');
  text = first == std::string::npos ? std::string("unknown ITK error")
                                    : text.substr(first, last - first + 1);
  constexpr size_t kMax = 300;
  if (text.size() > kMax) text = text.substr(0, kMax) + "...";
  return text;
}

itk::ImageIOBase::Pointer make_io(Format format) {
  switch (format) {
    case Format::kNifti:
      return itk::NiftiImageIO::New().GetPointer();
    case Format::kNrrd:
      return itk::NrrdImageIO::New().GetPointer();
    case Format::kMetaImage:
      return itk::MetaImageIO::New().GetPointer();
    case Format::kVtk:
      return itk::VTKImageIO::New().GetPointer();
    case Format::kDicom:
      return itk::GDCMImageIO::New().GetPointer();
  }
  return nullptr;
}

template <class T>
void convert_to_float(const std::vector<unsigned char>& buffer, float* out, size_t n) {
  const T* in = reinterpret_cast<const T*>(buffer.data());
  for (size_t i = 0; i < n; ++i) out[i] = static_cast<float>(in[i]);
}

// Reads the whole image of an ImageIO whose information was read into out[0..n).
void read_voxels(itk::ImageIOBase& io, size_t n, float* out) {
  itk::ImageIORegion region(io.GetNumberOfDimensions());
  for (unsigned d = 0; d < io.GetNumberOfDimensions(); ++d) {
    region.SetIndex(d, 0);
    region.SetSize(d, io.GetDimensions(d));
  }
  io.SetIORegion(region);
  using C = itk::IOComponentEnum;
  const C type = io.GetComponentType();
  if (type == C::FLOAT) {
    io.Read(out);
    return;
  }
  std::vector<unsigned char> buffer(n * io.GetComponentSize());
  io.Read(buffer.data());
  switch (type) {
    case C::UCHAR:
      convert_to_float<unsigned char>(buffer, out, n);
      break;
    case C::CHAR:
      convert_to_float<signed char>(buffer, out, n);
      break;
    case C::USHORT:
      convert_to_float<uint16_t>(buffer, out, n);
      break;
    case C::SHORT:
      convert_to_float<int16_t>(buffer, out, n);
      break;
    case C::UINT:
      convert_to_float<uint32_t>(buffer, out, n);
      break;
    case C::INT:
      convert_to_float<int32_t>(buffer, out, n);
      break;
    case C::ULONG:
      convert_to_float<unsigned long>(buffer, out, n);
      break;
    case C::LONG:
      convert_to_float<long>(buffer, out, n);
      break;
    case C::ULONGLONG:
      convert_to_float<unsigned long long>(buffer, out, n);
      break;
    case C::LONGLONG:
      convert_to_float<long long>(buffer, out, n);
      break;
    case C::DOUBLE:
      convert_to_float<double>(buffer, out, n);
      break;
    default:
      invalid("unsupported pixel type " + itk::ImageIOBase::GetComponentTypeAsString(type));
  }
}

// The frame an ImageIO read from a header, checked and padded to 3-D. Returns the voxel count.
int64_t take_frame(const itk::ImageIOBase& io, int64_t max_voxels, const std::string& what,
                   PlainImage& image) {
  const unsigned ndims = io.GetNumberOfDimensions();
  if (ndims < 1) invalid(what + ": the image has no dimensions");
  if (io.GetNumberOfComponents() != 1) {
    invalid(what + ": " + std::to_string(io.GetNumberOfComponents()) + " components per voxel (" +
            itk::ImageIOBase::GetPixelTypeAsString(io.GetPixelType()) +
            "); only scalar volumes are supported");
  }
  std::vector<int64_t> all_dims;
  for (unsigned d = 0; d < ndims; ++d)
    all_dims.push_back(static_cast<int64_t>(io.GetDimensions(d)));
  for (unsigned d = 3; d < ndims; ++d) {
    if (all_dims[d] != 1) {
      invalid(what + ": axis " + std::to_string(d) + " has size " + std::to_string(all_dims[d]) +
              "; only 3-D scalar volumes are supported");
    }
  }
  const int64_t voxels = checked_voxel_count(all_dims, max_voxels, what);
  const unsigned spatial = std::min(ndims, 3u);
  std::vector<double> spacing;
  for (unsigned d = 0; d < spatial; ++d) {
    image.dims[d] = all_dims[d];
    spacing.push_back(io.GetSpacing(d));
    image.spacing[d] = io.GetSpacing(d);
    image.origin[d] = io.GetOrigin(d);
    const auto axis = io.GetDirection(d);
    for (unsigned r = 0; r < 3; ++r) image.direction[r + 3 * d] = r == d ? 1.0 : 0.0;
    for (unsigned r = 0; r < spatial && r < axis.size(); ++r) image.direction[r + 3 * d] = axis[r];
  }
  check_spacing(spacing, what);
  for (double v : image.origin) {
    if (!std::isfinite(v)) invalid(what + ": origin is not finite");
  }
  for (double v : image.direction) {
    if (!std::isfinite(v)) invalid(what + ": direction is not finite");
  }
  image.pixel_type = itk::ImageIOBase::GetComponentTypeAsString(io.GetComponentType());
  return voxels;
}

// Bytes a legacy VTK binary file must hold after its header (ITK reports the header size).
void check_vtk_size(itk::VTKImageIO& io, const fs::path& path, int64_t voxels) {
  if (io.GetFileType() != itk::IOFileEnum::Binary) return;
  const int64_t expected = voxels * static_cast<int64_t>(io.GetComponentSize());
  const int64_t available =
      static_cast<int64_t>(fs::file_size(path)) - static_cast<int64_t>(io.GetHeaderSize());
  if (available < expected) {
    invalid("truncated data: " + path.filename().string() + " declares " +
            std::to_string(expected) + " scalar bytes (dims x type) but only " +
            std::to_string(std::max<int64_t>(available, 0)) + " follow the header");
  }
}

// --- DICOM series -------------------------------------------------------------------------------

struct Slice {
  fs::path file;
  itk::GDCMImageIO::Pointer io;
  PlainImage frame;     // header only
  double position = 0;  // along the slice normal, mm
};

Slice read_slice_header(const std::string& file, int64_t max_voxels) {
  Slice s;
  s.file = file;
  s.io = itk::GDCMImageIO::New();
  s.io->SetFileName(file);
  s.io->ReadImageInformation();
  take_frame(*s.io, max_voxels, s.file.filename().string(), s.frame);
  return s;
}

std::string dims_text(const std::array<int64_t, 3>& d) {
  return std::to_string(d[0]) + "x" + std::to_string(d[1]) + "x" + std::to_string(d[2]);
}

Vec3 column(const PlainImage& image, int d) {
  return {image.direction[3 * d], image.direction[3 * d + 1], image.direction[3 * d + 2]};
}

// Checks that the slices form one regular grid (equal size, pixel spacing and orientation; distinct
// positions along the normal with uniform steps; no in-plane shift), sorts them by position and
// returns the slice step in mm.
double check_and_sort_slices(std::vector<Slice>& slices, const std::string& what) {
  const PlainImage& first = slices.front().frame;
  const std::string first_name = slices.front().file.filename().string();
  if (slices.size() > 1 && first.dims[2] != 1) {
    invalid(what + ": multi-frame file " + first_name + " in a series of several files");
  }
  const Vec3 normal = column(first, 2);
  for (Slice& s : slices) {
    const std::string name = s.file.filename().string();
    if (s.frame.dims != first.dims) {
      invalid("inconsistent slices in " + what + ": " + name + " is " + dims_text(s.frame.dims) +
              " but " + first_name + " is " + dims_text(first.dims));
    }
    for (size_t n = 0; n < 9; ++n) {
      if (std::abs(s.frame.direction[n] - first.direction[n]) > 1e-4) {
        invalid("inconsistent slices in " + what + ": " + name +
                " has another orientation (ImageOrientationPatient) than " + first_name);
      }
    }
    for (int d = 0; d < 2; ++d) {
      if (std::abs(s.frame.spacing[d] - first.spacing[d]) > 1e-4 * first.spacing[d]) {
        invalid("inconsistent slices in " + what + ": " + name +
                " has another pixel spacing than " + first_name);
      }
    }
    s.position = dot(normal, s.frame.origin);
  }
  std::stable_sort(slices.begin(), slices.end(),
                   [](const Slice& a, const Slice& b) { return a.position < b.position; });
  if (slices.size() == 1) return first.spacing[2];
  const double step =
      (slices.back().position - slices.front().position) / static_cast<double>(slices.size() - 1);
  const double tolerance = 1e-3 + 1e-2 * std::abs(step);
  const Vec3 o0 = slices[0].frame.origin;
  for (size_t k = 1; k < slices.size(); ++k) {
    const std::string a = slices[k - 1].file.filename().string();
    const std::string b = slices[k].file.filename().string();
    const double gap = slices[k].position - slices[k - 1].position;
    if (gap <= 1e-6) {
      invalid("inconsistent slices in " + what + ": " + a + " and " + b +
              " lie at the same position " + std::to_string(slices[k].position) + " mm");
    }
    if (std::abs(gap - step) > tolerance) {
      std::ostringstream message;
      message << "inconsistent slices in " << what << ": non-uniform slice spacing, " << a << " -> "
              << b << " is " << gap << " mm but the mean step is " << step << " mm";
      invalid(message.str());
    }
    const Vec3& o = slices[k].frame.origin;
    const Vec3 offset = {o[0] - o0[0], o[1] - o0[1], o[2] - o0[2]};
    const double along = dot(offset, normal);
    const Vec3 in_plane = {offset[0] - along * normal[0], offset[1] - along * normal[1],
                           offset[2] - along * normal[2]};
    const double shift = std::sqrt(dot(in_plane, in_plane));
    if (shift > 1e-2 + 1e-2 * std::min(first.spacing[0], first.spacing[1])) {
      invalid("inconsistent slices in " + what + ": " + b + " is shifted in-plane by " +
              std::to_string(shift) + " mm");
    }
  }
  return step;
}

using FloatImage = itk::Image<float, 3>;

template <class Image>
void set_frame(Image& image, const PlainImage& plain) {
  typename Image::RegionType region;
  typename Image::SpacingType spacing;
  typename Image::PointType origin;
  typename Image::DirectionType direction;
  for (unsigned d = 0; d < 3; ++d) {
    region.SetSize(d, static_cast<itk::SizeValueType>(plain.dims[d]));
    region.SetIndex(d, 0);
    spacing[d] = plain.spacing[d];
    origin[d] = plain.origin[d];
    for (unsigned r = 0; r < 3; ++r) direction(r, d) = plain.direction[r + 3 * d];
  }
  image.SetRegions(region);
  image.SetSpacing(spacing);
  image.SetOrigin(origin);
  image.SetDirection(direction);
}

}  // namespace

PlainImage itk_read_file(const fs::path& path, Format format, int64_t max_voxels,
                         bool with_voxels) {
  const std::string what = path.filename().string();
  itk::ImageIOBase::Pointer io = make_io(format);
  PlainImage image;
  try {
    io->SetFileName(path.string());
    io->ReadImageInformation();
    const int64_t voxels = take_frame(*io, max_voxels, what, image);
    if (format == Format::kVtk) {
      check_vtk_size(static_cast<itk::VTKImageIO&>(*io), path, voxels);
    }
    if (with_voxels) {
      image.data.resize(static_cast<size_t>(voxels));
      read_voxels(*io, image.data.size(), image.data.data());
    }
  } catch (const itk::ExceptionObject& e) {
    invalid("cannot read " + what + ": " + itk_message(e));
  } catch (const std::bad_alloc&) {
    throw ResourceExhausted(kStage, "out of memory reading " + what);
  }
  image.file_bytes = static_cast<int64_t>(fs::file_size(path));
  return image;
}

PlainImage itk_read_dicom(const fs::path& dir, const std::string& series_uid, int64_t max_voxels) {
  const std::string what = "DICOM folder " + dir.string();
  std::error_code ec;
  if (fs::directory_iterator(dir, ec) == fs::directory_iterator()) {
    if (ec) invalid("cannot list " + what + ": " + ec.message());
    invalid(what + " is empty");
  }
  std::vector<std::string> uids;
  auto names = itk::GDCMSeriesFileNames::New();
  try {
    // Group by SeriesInstanceUID only: splitting by size or position would hide inconsistent
    // slices.
    names->SetUseSeriesDetails(false);
    names->SetDirectory(dir.string());
    uids = names->GetSeriesUIDs();
  } catch (const itk::ExceptionObject& e) {
    invalid("cannot scan " + what + ": " + itk_message(e));
  }
  if (uids.empty()) invalid(what + " holds no DICOM image series");

  std::string uid;
  if (!series_uid.empty()) {
    if (std::find(uids.begin(), uids.end(), series_uid) == uids.end()) {
      std::string known;
      for (const auto& u : uids) known += (known.empty() ? "" : ", ") + u;
      invalid(what + " has no series '" + series_uid + "' (series: " + known + ")");
    }
    uid = series_uid;
  } else {
    size_t most = 0;
    for (const auto& u : uids) {
      const size_t count = names->GetFileNames(u).size();
      if (count > most) {
        most = count;
        uid = u;
      }
    }
  }
  const std::vector<std::string> files = names->GetFileNames(uid);
  if (files.empty()) invalid(what + ": series " + uid + " has no readable files");

  std::vector<Slice> slices;
  PlainImage image;
  try {
    for (const auto& file : files) {
      slices.push_back(read_slice_header(file, max_voxels));
      image.file_bytes += static_cast<int64_t>(fs::file_size(file));
    }
  } catch (const itk::ExceptionObject& e) {
    invalid("cannot read a slice of " + what + ": " + itk_message(e));
  }
  const double step = check_and_sort_slices(slices, what);

  const PlainImage& first = slices.front().frame;
  const std::vector<int64_t> dims = {first.dims[0], first.dims[1],
                                     first.dims[2] * static_cast<int64_t>(slices.size())};
  const int64_t voxels = checked_voxel_count(dims, max_voxels, what);
  check_spacing({first.spacing[0], first.spacing[1], step}, what + " (slice step)");
  image.dims = {dims[0], dims[1], dims[2]};
  image.spacing = {first.spacing[0], first.spacing[1], step};
  image.origin = first.origin;
  image.direction = first.direction;
  image.pixel_type = first.pixel_type;
  image.series_uid = uid;
  try {
    image.data.resize(static_cast<size_t>(voxels));
    const auto per_file = static_cast<size_t>(first.dims[0] * first.dims[1] * first.dims[2]);
    for (size_t k = 0; k < slices.size(); ++k) {
      read_voxels(*slices[k].io, per_file, image.data.data() + k * per_file);
      slices[k].io = nullptr;  // release the slice's DICOM dataset
    }
  } catch (const itk::ExceptionObject& e) {
    invalid("cannot read the voxels of " + what + ": " + itk_message(e));
  } catch (const std::bad_alloc&) {
    throw ResourceExhausted(kStage, "out of memory reading " + what);
  }
  spdlog::debug("read DICOM series with {} slices, {} voxels", slices.size(), voxels);
  return image;
}

void itk_write(const PlainImage& plain, const float* data, size_t n, const fs::path& path,
               Format format, bool compress) {
  try {
    auto image = FloatImage::New();
    set_frame(*image, plain);
    auto container = FloatImage::PixelContainer::New();
    // A view of the caller's voxels: ITK neither copies nor frees them.
    container->SetImportPointer(const_cast<float*>(data), n, false);
    image->SetPixelContainer(container);
    auto writer = itk::ImageFileWriter<FloatImage>::New();
    writer->SetImageIO(make_io(format));
    writer->SetFileName(path.string());
    writer->SetInput(image);
    writer->SetUseCompression(compress);
    writer->Update();
  } catch (const itk::ExceptionObject& e) {
    invalid("cannot write " + path.string() + ": " + itk_message(e));
  }
}

void itk_write_dicom_slice(const PlainImage& plain, const fs::path& file,
                           const DicomSliceTags& tags) {
  using SliceImage = itk::Image<int16_t, 3>;
  auto number = [](double v) {
    std::ostringstream s;
    s.precision(10);
    s << v;
    return s.str();
  };
  try {
    auto image = SliceImage::New();
    set_frame(*image, plain);
    image->Allocate();
    int16_t* out = image->GetBufferPointer();
    for (size_t n = 0; n < plain.data.size(); ++n) {
      out[n] = static_cast<int16_t>(std::clamp(std::lround(plain.data[n]), -32768L, 32767L));
    }
    auto io = itk::GDCMImageIO::New();
    io->KeepOriginalUIDOn();
    // ImageFileWriter hands the image's dictionary to the ImageIO, so the tags go on the image.
    itk::MetaDataDictionary& dict = image->GetMetaDataDictionary();
    const auto& d = plain.direction;
    const auto& o = plain.origin;
    const std::string iop = number(d[0]) + "\\" + number(d[1]) + "\\" + number(d[2]) + "\\" +
                            number(d[3]) + "\\" + number(d[4]) + "\\" + number(d[5]);
    const std::string ipp = number(o[0]) + "\\" + number(o[1]) + "\\" + number(o[2]);
    itk::EncapsulateMetaData<std::string>(dict, "0008|0016", "1.2.840.10008.5.1.4.1.1.2");
    itk::EncapsulateMetaData<std::string>(dict, "0008|0018", tags.sop_instance_uid);
    itk::EncapsulateMetaData<std::string>(dict, "0008|0060", "CT");
    itk::EncapsulateMetaData<std::string>(dict, "0020|000d", tags.study_uid);
    itk::EncapsulateMetaData<std::string>(dict, "0020|000e", tags.series_uid);
    itk::EncapsulateMetaData<std::string>(dict, "0020|0052", tags.frame_of_reference_uid);
    itk::EncapsulateMetaData<std::string>(dict, "0020|0013", std::to_string(tags.instance_number));
    itk::EncapsulateMetaData<std::string>(dict, "0020|0032", ipp);
    itk::EncapsulateMetaData<std::string>(dict, "0020|0037", iop);
    itk::EncapsulateMetaData<std::string>(dict, "0018|0050", number(tags.slice_thickness));
    itk::EncapsulateMetaData<std::string>(dict, "0028|1052", "0");
    itk::EncapsulateMetaData<std::string>(dict, "0028|1053", "1");
    auto writer = itk::ImageFileWriter<SliceImage>::New();
    writer->SetImageIO(io);
    writer->SetFileName(file.string());
    writer->SetInput(image);
    writer->Update();
  } catch (const itk::ExceptionObject& e) {
    invalid("cannot write " + file.string() + ": " + itk_message(e));
  }
}

}  // namespace angiomesh::volume::detail
