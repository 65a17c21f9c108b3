// Header pre-flight of each file format, without ITK: magic, declared dims against the voxel limit,
// spacing, and declared data bytes against what the file holds. ITK's readers are lenient
// (nifticlib silently replaces a zero or NaN pixdim by 1, and every reader allocates the declared
// size before noticing a short file), so these checks run first and name what is wrong.
#include "angiomesh/util/error.h"
#include "angiomesh/volume/internal.h"

#include <spdlog/spdlog.h>
#include <zlib.h>

#include <algorithm>
#include <array>
#include <bit>
#include <cctype>
#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>
#include <map>
#include <optional>
#include <sstream>

namespace angiomesh::volume::detail {
namespace {

namespace fs = std::filesystem;

constexpr size_t kMaxHeaderBytes = size_t{1} << 20;  // text headers longer than this are refused
// A gzip stream may carry this many bytes past the declared data (padding written by some tools)
// before it counts as inflating past its header.
constexpr int64_t kGzipSlackBytes = int64_t{1} << 20;

[[noreturn]] void invalid(const std::string& message) {
  throw InvalidInput(kStage, message);
}

std::string name_of(const fs::path& path) {
  return path.filename().string();
}

int64_t size_of(const fs::path& path) {
  std::error_code ec;
  const auto size = fs::file_size(path, ec);
  if (ec) invalid("cannot read the size of " + path.string() + ": " + ec.message());
  return static_cast<int64_t>(size);
}

std::string read_prefix(const fs::path& path, size_t n) {
  std::ifstream in(path, std::ios::binary);
  if (!in) invalid("cannot open " + path.string());
  std::string bytes(n, '\0');
  in.read(bytes.data(), static_cast<std::streamsize>(n));
  bytes.resize(static_cast<size_t>(in.gcount()));
  return bytes;
}

std::string lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return s;
}

std::string trim(const std::string& s) {
  const auto first = s.find_first_not_of(" \t\r\n");
  if (first == std::string::npos) return {};
  const auto last = s.find_last_not_of(" \t\r\n");
  return s.substr(first, last - first + 1);
}

// Declared bytes = voxels * bytes_per_voxel without overflow (voxels is already <= max_voxels).
int64_t data_bytes(int64_t voxels, int64_t bytes_per_voxel, const std::string& what) {
  if (bytes_per_voxel <= 0 || voxels > std::numeric_limits<int64_t>::max() / bytes_per_voxel) {
    invalid(what + ": declared data size overflows");
  }
  return voxels * bytes_per_voxel;
}

// --- gzip ---------------------------------------------------------------------------------------

void check_gzip_magic(const fs::path& path) {
  const std::string head = read_prefix(path, 2);
  if (head.size() < 2 || static_cast<unsigned char>(head[0]) != 0x1f ||
      static_cast<unsigned char>(head[1]) != 0x8b) {
    invalid("bad magic: " + name_of(path) +
            " is named .gz but does not start with the gzip "
            "signature 1f 8b");
  }
}

struct GzFile {
  gzFile file = nullptr;
  explicit GzFile(const fs::path& path) : file(gzopen(path.c_str(), "rb")) {
    if (!file) invalid("cannot open " + path.string());
    gzbuffer(file, 1 << 17);
  }
  ~GzFile() {
    if (file) gzclose(file);
  }
  GzFile(const GzFile&) = delete;
  GzFile& operator=(const GzFile&) = delete;
};

// Reads up to n inflated bytes from the start of a gzip file.
std::string gzip_prefix(const fs::path& path, size_t n) {
  GzFile gz(path);
  std::string bytes(n, '\0');
  const int got = gzread(gz.file, bytes.data(), static_cast<unsigned>(n));
  if (got < 0) {
    int err = 0;
    invalid("corrupt gzip stream in " + name_of(path) + ": " + gzerror(gz.file, &err));
  }
  bytes.resize(static_cast<size_t>(got));
  return bytes;
}

// --- NIfTI --------------------------------------------------------------------------------------

template <class T>
T load(const std::string& bytes, size_t offset, bool swap) {
  T value;
  std::memcpy(&value, bytes.data() + offset, sizeof(T));
  if (swap) {
    auto raw = std::bit_cast<std::array<unsigned char, sizeof(T)>>(value);
    std::reverse(raw.begin(), raw.end());
    value = std::bit_cast<T>(raw);
  }
  return value;
}

struct NiftiType {
  int64_t bytes;
  const char* itk_name;
};

std::optional<NiftiType> nifti_type(int datatype) {
  switch (datatype) {
    case 2:
      return NiftiType{1, "unsigned_char"};
    case 4:
      return NiftiType{2, "short"};
    case 8:
      return NiftiType{4, "int"};
    case 16:
      return NiftiType{4, "float"};
    case 64:
      return NiftiType{8, "double"};
    case 256:
      return NiftiType{1, "char"};
    case 512:
      return NiftiType{2, "unsigned_short"};
    case 768:
      return NiftiType{4, "unsigned_int"};
    case 1024:
      return NiftiType{8, "long_long"};
    case 1280:
      return NiftiType{8, "unsigned_long_long"};
    default:
      return std::nullopt;
  }
}

// --- key/value text headers ---------------------------------------------------------------------

// Reads text lines from the start of a file until `stop(line)` is true, an empty line when
// stop_at_blank, or EOF. Returns the byte offset just past the last line read.
template <class Stop>
int64_t read_header_lines(std::ifstream& in, const fs::path& path, bool stop_at_blank,
                          std::vector<std::string>* lines, Stop stop) {
  int64_t offset = 0;
  std::string line;
  while (std::getline(in, line)) {
    offset += static_cast<int64_t>(line.size()) + 1;
    if (static_cast<size_t>(offset) > kMaxHeaderBytes) {
      invalid(name_of(path) + ": header is longer than " + std::to_string(kMaxHeaderBytes) +
              " bytes (not a text header?)");
    }
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (stop_at_blank && trim(line).empty()) return offset;
    lines->push_back(line);
    if (stop(line)) return offset;
  }
  return -1;  // EOF before the end of the header
}

std::vector<std::string> split_ws(const std::string& s) {
  std::istringstream in(s);
  std::vector<std::string> out;
  for (std::string token; in >> token;) out.push_back(token);
  return out;
}

std::vector<double> parse_numbers(const std::string& value, const std::string& what) {
  std::vector<double> out;
  for (const auto& token : split_ws(value)) {
    const std::string t = lower(token);
    if (t == "nan") {
      out.push_back(std::numeric_limits<double>::quiet_NaN());
      continue;
    }
    try {
      size_t used = 0;
      out.push_back(std::stod(token, &used));
      if (used != token.size()) throw std::invalid_argument(token);
    } catch (const std::exception&) {
      invalid(what + ": '" + token + "' is not a number");
    }
  }
  return out;
}

std::vector<int64_t> parse_dims(const std::string& value, const std::string& what) {
  std::vector<int64_t> out;
  for (const auto& token : split_ws(value)) {
    try {
      size_t used = 0;
      const long long v = std::stoll(token, &used);
      if (used != token.size()) throw std::invalid_argument(token);
      out.push_back(v);
    } catch (const std::exception&) {
      invalid(what + ": '" + token + "' is not an integer size");
    }
  }
  return out;
}

// Compares the bytes a header declares with what the data file holds. Detached raw files must
// match exactly; data embedded after a header must at least be complete (trailing bytes are
// tolerated and logged).
void check_data_bytes(const std::string& what, int64_t expected, int64_t available, bool exact) {
  if (available < expected) {
    invalid("truncated data: " + what + " declares " + std::to_string(expected) +
            " data bytes (dims x type) but only " +
            std::to_string(std::max<int64_t>(available, 0)) + " are present");
  }
  if (available > expected) {
    if (exact) {
      invalid("dims x type != bytes: " + what + " declares " + std::to_string(expected) +
              " data bytes but the data file holds " + std::to_string(available));
    }
    spdlog::debug("{}: {} bytes after the declared data are ignored", what, available - expected);
  }
}

// MetaIO's element types and their sizes (metaTypes.h: MET_LONG is 4 bytes).
std::optional<std::pair<int64_t, const char*>> meta_type(const std::string& name) {
  static const std::map<std::string, std::pair<int64_t, const char*>> kTypes = {
      {"MET_CHAR", {1, "char"}},
      {"MET_UCHAR", {1, "unsigned_char"}},
      {"MET_SHORT", {2, "short"}},
      {"MET_USHORT", {2, "unsigned_short"}},
      {"MET_INT", {4, "int"}},
      {"MET_UINT", {4, "unsigned_int"}},
      {"MET_LONG", {4, "long"}},
      {"MET_ULONG", {4, "unsigned_long"}},
      {"MET_LONG_LONG", {8, "long_long"}},
      {"MET_ULONG_LONG", {8, "unsigned_long_long"}},
      {"MET_FLOAT", {4, "float"}},
      {"MET_DOUBLE", {8, "double"}},
  };
  const auto it = kTypes.find(name);
  if (it == kTypes.end()) return std::nullopt;
  return it->second;
}

std::optional<std::pair<int64_t, const char*>> nrrd_type(const std::string& name) {
  static const std::map<std::string, std::pair<int64_t, const char*>> kTypes = {
      {"signed char", {1, "char"}},
      {"int8", {1, "char"}},
      {"int8_t", {1, "char"}},
      {"uchar", {1, "unsigned_char"}},
      {"unsigned char", {1, "unsigned_char"}},
      {"uint8", {1, "unsigned_char"}},
      {"uint8_t", {1, "unsigned_char"}},
      {"short", {2, "short"}},
      {"short int", {2, "short"}},
      {"signed short", {2, "short"}},
      {"signed short int", {2, "short"}},
      {"int16", {2, "short"}},
      {"int16_t", {2, "short"}},
      {"ushort", {2, "unsigned_short"}},
      {"unsigned short", {2, "unsigned_short"}},
      {"unsigned short int", {2, "unsigned_short"}},
      {"uint16", {2, "unsigned_short"}},
      {"uint16_t", {2, "unsigned_short"}},
      {"int", {4, "int"}},
      {"signed int", {4, "int"}},
      {"int32", {4, "int"}},
      {"int32_t", {4, "int"}},
      {"uint", {4, "unsigned_int"}},
      {"unsigned int", {4, "unsigned_int"}},
      {"uint32", {4, "unsigned_int"}},
      {"uint32_t", {4, "unsigned_int"}},
      {"longlong", {8, "long_long"}},
      {"long long", {8, "long_long"}},
      {"long long int", {8, "long_long"}},
      {"signed long long", {8, "long_long"}},
      {"signed long long int", {8, "long_long"}},
      {"int64", {8, "long_long"}},
      {"int64_t", {8, "long_long"}},
      {"ulonglong", {8, "unsigned_long_long"}},
      {"unsigned long long", {8, "unsigned_long_long"}},
      {"unsigned long long int", {8, "unsigned_long_long"}},
      {"uint64", {8, "unsigned_long_long"}},
      {"uint64_t", {8, "unsigned_long_long"}},
      {"float", {4, "float"}},
      {"double", {8, "double"}},
  };
  const auto it = kTypes.find(lower(trim(name)));
  if (it == kTypes.end()) return std::nullopt;
  return it->second;
}

// Spatial axes are the first three; any further axis must have size 1.
void check_extra_dims(const std::vector<int64_t>& dims, const std::string& what) {
  for (size_t i = 3; i < dims.size(); ++i) {
    if (dims[i] != 1) {
      invalid(what + ": axis " + std::to_string(i) + " has size " + std::to_string(dims[i]) +
              "; only 3-D scalar volumes are supported (no time series or vector images)");
    }
  }
}

}  // namespace

// --- shared checks ------------------------------------------------------------------------------

const char* format_name(Format format) {
  switch (format) {
    case Format::kNifti:
      return "nifti";
    case Format::kNrrd:
      return "nrrd";
    case Format::kMetaImage:
      return "metaimage";
    case Format::kVtk:
      return "vtk";
    case Format::kDicom:
      return "dicom";
  }
  return "unknown";
}

bool is_gzip_name(const fs::path& path) {
  return lower(path.extension().string()) == ".gz";
}

Format format_of(const fs::path& path) {
  std::error_code ec;
  if (fs::is_directory(path, ec)) return Format::kDicom;
  const std::string name = lower(path.filename().string());
  auto ends_with = [&](const char* suffix) { return name.ends_with(suffix); };
  if (ends_with(".nii") || ends_with(".nii.gz")) return Format::kNifti;
  if (ends_with(".nrrd") || ends_with(".nhdr")) return Format::kNrrd;
  if (ends_with(".mha") || ends_with(".mhd")) return Format::kMetaImage;
  if (ends_with(".vtk")) return Format::kVtk;
  invalid("unknown volume format of '" + path.filename().string() +
          "': expected .nii, .nii.gz, .nrrd, .nhdr, .mha, .mhd, .vtk or a DICOM folder");
}

int64_t checked_voxel_count(const std::vector<int64_t>& dims, int64_t max_voxels,
                            const std::string& what) {
  int64_t count = 1;
  bool over = false;
  for (size_t i = 0; i < dims.size(); ++i) {
    if (dims[i] <= 0) {
      invalid(what + ": dimension " + std::to_string(i) + " is " + std::to_string(dims[i]) +
              " (must be > 0)");
    }
    if (count > std::numeric_limits<int64_t>::max() / dims[i]) {
      over = true;
    } else {
      count *= dims[i];
    }
  }
  if (over || count > max_voxels) {
    std::string shape;
    for (size_t i = 0; i < dims.size(); ++i) {
      if (i > 0) shape += 'x';
      shape += std::to_string(dims[i]);
    }
    throw ResourceExhausted(kStage, what + ": " + shape + " voxels exceed the limit of " +
                                        std::to_string(max_voxels) + " voxels (max_voxels)");
  }
  return count;
}

void check_spacing(const std::vector<double>& spacing, const std::string& what) {
  for (size_t i = 0; i < spacing.size(); ++i) {
    if (!std::isfinite(spacing[i]) || spacing[i] <= 0) {
      std::ostringstream value;
      value << spacing[i];
      invalid(what + ": spacing along axis " + std::to_string(i) + " is " + value.str() +
              " (must be finite and > 0)");
    }
  }
}

std::pair<double, double> apply_non_finite_policy(std::vector<float>& data,
                                                  const std::array<int64_t, 3>& dims,
                                                  NonFinitePolicy policy, const std::string& what) {
  float lo = std::numeric_limits<float>::infinity();
  float hi = -std::numeric_limits<float>::infinity();
  int64_t bad = 0;
  int64_t first_bad = -1;
  for (size_t n = 0; n < data.size(); ++n) {
    const float v = data[n];
    if (std::isfinite(v)) {
      lo = std::min(lo, v);
      hi = std::max(hi, v);
    } else {
      if (first_bad < 0) first_bad = static_cast<int64_t>(n);
      ++bad;
    }
  }
  if (bad == 0) return {lo, hi};
  const int64_t i = first_bad % dims[0];
  const int64_t j = (first_bad / dims[0]) % dims[1];
  const int64_t k = first_bad / (dims[0] * dims[1]);
  const std::string where = std::to_string(bad) + " of " + std::to_string(data.size()) +
                            " voxels are NaN or Inf (first at voxel " + std::to_string(i) + "," +
                            std::to_string(j) + "," + std::to_string(k) + ")";
  if (bad == static_cast<int64_t>(data.size())) {
    invalid(what + ": every voxel is NaN or Inf; there is no finite intensity");
  }
  if (policy == NonFinitePolicy::kReject) {
    invalid(what + ": " + where + "; pass NonFinitePolicy::kReplaceWithMinimum to replace them");
  }
  spdlog::warn("{}: {}; replaced by the finite minimum {}", what, where, lo);
  for (float& v : data) {
    if (!std::isfinite(v)) v = lo;
  }
  return {lo, hi};
}

// --- NIfTI-1 / NIfTI-2 --------------------------------------------------------------------------

namespace {

// The LPS frame of a NIfTI-2 header, following the NIfTI rules for its two transforms (RAS in the
// file; LPS = diag(-1,-1,1) RAS, as ITK does for NIfTI-1).
void nifti2_frame(const std::string& head, bool swap, const std::vector<int64_t>& dims,
                  const std::vector<double>& pixdim, NiftiLayout& out) {
  const int32_t qform_code = load<int32_t>(head, 344, swap);
  const int32_t sform_code = load<int32_t>(head, 348, swap);
  double affine[3][4] = {};  // RAS, columns i, j, k, offset
  if (sform_code > 0) {
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 4; ++c) affine[r][c] = load<double>(head, 400 + 32 * r + 8 * c, swap);
  } else if (qform_code > 0) {
    const double b = load<double>(head, 352, swap), c = load<double>(head, 360, swap),
                 d = load<double>(head, 368, swap);
    const double a = std::sqrt(std::max(0.0, 1.0 - (b * b + c * c + d * d)));
    const double rot[3][3] = {
        {a * a + b * b - c * c - d * d, 2 * (b * c - a * d), 2 * (b * d + a * c)},
        {2 * (b * c + a * d), a * a + c * c - b * b - d * d, 2 * (c * d - a * b)},
        {2 * (b * d - a * c), 2 * (c * d + a * b), a * a + d * d - c * c - b * b}};
    const double qfac = pixdim[0] < 0 ? -1.0 : 1.0;
    for (int r = 0; r < 3; ++r) {
      for (int col = 0; col < 3; ++col) {
        affine[r][col] = rot[r][col] * pixdim[col + 1] * (col == 2 ? qfac : 1.0);
      }
      affine[r][3] = load<double>(head, 376 + 8 * r, swap);
    }
  } else {
    for (int r = 0; r < 3; ++r) affine[r][r] = pixdim[r + 1];
  }
  const double lps[3] = {-1, -1, 1};
  for (int col = 0; col < 3; ++col) {
    double norm = 0;
    for (int r = 0; r < 3; ++r) norm += affine[r][col] * affine[r][col];
    norm = std::sqrt(norm);
    if (!(norm > 0) || !std::isfinite(norm)) {
      invalid("NIfTI-2 transform has a zero or non-finite axis " + std::to_string(col));
    }
    out.spacing[col] = norm;
    for (int r = 0; r < 3; ++r) out.direction[r + 3 * col] = lps[r] * affine[r][col] / norm;
    out.dims[col] = col < static_cast<int>(dims.size()) ? dims[col] : 1;
  }
  for (int r = 0; r < 3; ++r) out.origin[r] = lps[r] * affine[r][3];
}

}  // namespace

HeaderFacts preflight_nifti(const fs::path& path, int64_t max_voxels) {
  const std::string what = name_of(path);
  const bool gz = is_gzip_name(path);
  if (gz) check_gzip_magic(path);
  const std::string head = gz ? gzip_prefix(path, 544) : read_prefix(path, 544);
  if (head.size() < 4)
    invalid("truncated NIfTI header: " + what + " has " + std::to_string(head.size()) +
            " header bytes");

  const int32_t sizeof_hdr = load<int32_t>(head, 0, false);
  const int32_t swapped = load<int32_t>(head, 0, true);
  int version = 0;
  bool swap = false;
  if (sizeof_hdr == 348 || swapped == 348) {
    version = 1;
    swap = sizeof_hdr != 348;
  } else if (sizeof_hdr == 540 || swapped == 540) {
    version = 2;
    swap = sizeof_hdr != 540;
  } else {
    invalid("bad magic: " + what + " is not NIfTI (sizeof_hdr is " + std::to_string(sizeof_hdr) +
            ", expected 348 for NIfTI-1 or 540 for NIfTI-2)");
  }
  const size_t header_size = version == 1 ? 348 : 540;
  if (head.size() < header_size) {
    invalid("truncated NIfTI header: " + what + " has " + std::to_string(head.size()) + " of " +
            std::to_string(header_size) + " header bytes");
  }

  std::vector<int64_t> dim(8);
  std::vector<double> pixdim(8);
  int datatype = 0, bitpix = 0;
  double vox_offset = 0, slope = 0, inter = 0;
  if (version == 1) {
    const std::string magic = head.substr(344, 4);
    if (magic == std::string("ni1\0", 4)) {
      invalid("bad magic: " + what +
              " is the header of a .hdr/.img pair (magic 'ni1'), not a "
              "single-file .nii");
    }
    if (magic != std::string("n+1\0", 4)) {
      invalid("bad magic: " + what + " has NIfTI-1 magic '" + trim(magic.substr(0, 3)) +
              "', expected 'n+1' (Analyze 7.5 files are not supported)");
    }
    for (int i = 0; i < 8; ++i) dim[i] = load<int16_t>(head, 40 + 2 * i, swap);
    datatype = load<int16_t>(head, 70, swap);
    bitpix = load<int16_t>(head, 72, swap);
    for (int i = 0; i < 8; ++i) pixdim[i] = load<float>(head, 76 + 4 * i, swap);
    vox_offset = load<float>(head, 108, swap);
    slope = load<float>(head, 112, swap);
    inter = load<float>(head, 116, swap);
  } else {
    const std::string magic = head.substr(4, 8);
    if (magic != std::string("n+2\0\r\n\032\n", 8)) {
      invalid("bad magic: " + what + " has a NIfTI-2 sizeof_hdr but not the magic 'n+2'");
    }
    datatype = load<int16_t>(head, 12, swap);
    bitpix = load<int16_t>(head, 14, swap);
    for (int i = 0; i < 8; ++i) dim[i] = load<int64_t>(head, 16 + 8 * i, swap);
    for (int i = 0; i < 8; ++i) pixdim[i] = load<double>(head, 104 + 8 * i, swap);
    vox_offset = static_cast<double>(load<int64_t>(head, 168, swap));
    slope = load<double>(head, 176, swap);
    inter = load<double>(head, 184, swap);
  }

  const int64_t ndim = dim[0];
  if (ndim < 1 || ndim > 7) {
    invalid(what + ": dim[0] is " + std::to_string(ndim) + " (must be 1..7)");
  }
  std::vector<int64_t> dims(dim.begin() + 1, dim.begin() + 1 + ndim);
  check_extra_dims(dims, what);
  const int64_t voxels = checked_voxel_count(dims, max_voxels, what);
  check_spacing(
      std::vector<double>(pixdim.begin() + 1, pixdim.begin() + 1 + std::min<int64_t>(ndim, 3)),
      what + " (pixdim)");

  const auto type = nifti_type(datatype);
  if (!type) {
    invalid(what + ": unsupported NIfTI datatype " + std::to_string(datatype) +
            " (only scalar integer and floating-point voxels)");
  }
  if (bitpix != 8 * type->bytes) {
    invalid(what + ": bitpix " + std::to_string(bitpix) + " does not match datatype " +
            std::to_string(datatype) + " (" + std::to_string(8 * type->bytes) + " bits)");
  }
  if (!std::isfinite(vox_offset) || vox_offset < static_cast<double>(header_size) ||
      vox_offset > 1e15) {
    invalid(what + ": vox_offset " + std::to_string(vox_offset) + " is not a valid data offset");
  }
  const int64_t data_offset = static_cast<int64_t>(vox_offset);
  const int64_t expected = data_bytes(voxels, type->bytes, what);
  // A gzip stream's inflated length is checked while its voxels are decoded (read_nifti_voxels):
  // one bounded pass instead of two, never more than the declared size plus a small slack.
  if (!gz) {
    check_data_bytes(what + " (from offset " + std::to_string(data_offset) + ")", expected,
                     size_of(path) - data_offset, false);
  }
  HeaderFacts facts{type->itk_name, voxels, {}};
  if (version == 2) nifti2_frame(head, swap, dims, pixdim, facts.nifti);
  facts.nifti.version = version;
  facts.nifti.data_offset = data_offset;
  facts.nifti.datatype = datatype;
  facts.nifti.swap = swap;
  facts.nifti.gzip = gz;
  // As nifticlib: a zero or non-finite slope means "not scaled".
  if (std::isfinite(slope) && slope != 0) {
    facts.nifti.slope = slope;
    facts.nifti.inter = std::isfinite(inter) ? inter : 0;
  }
  return facts;
}

namespace {

template <class T>
void decode_chunk(const char* in, size_t count, bool swap, double slope, double inter, float* out) {
  const bool scaled = slope != 1 || inter != 0;
  for (size_t i = 0; i < count; ++i) {
    T value;
    std::memcpy(&value, in + i * sizeof(T), sizeof(T));
    if (swap) {
      auto raw = std::bit_cast<std::array<unsigned char, sizeof(T)>>(value);
      std::reverse(raw.begin(), raw.end());
      value = std::bit_cast<T>(raw);
    }
    out[i] = scaled ? static_cast<float>(static_cast<double>(value) * slope + inter)
                    : static_cast<float>(value);
  }
}

}  // namespace

void read_nifti_voxels(const fs::path& path, const NiftiLayout& layout, size_t n,
                       std::vector<float>& out) {
  const auto type = nifti_type(layout.datatype);
  if (!type) invalid(name_of(path) + ": unsupported NIfTI datatype");
  const size_t element = static_cast<size_t>(type->bytes);
  const size_t chunk_elements = size_t{1} << 18;
  std::vector<char> chunk(chunk_elements * element);
  std::vector<float> decoded(chunk_elements);
  // Appending decoded chunks spares the zero-filling pass a resize() would make over n floats.
  out.clear();
  out.reserve(n);
  std::optional<GzFile> gz;
  std::ifstream plain;
  if (layout.gzip) {
    gz.emplace(path);
    if (gzseek(gz->file, static_cast<z_off_t>(layout.data_offset), SEEK_SET) < 0) {
      invalid("truncated data: " + name_of(path) + " ends before its vox_offset");
    }
  } else {
    plain.open(path, std::ios::binary);
    if (!plain) invalid("cannot open " + path.string());
    plain.seekg(layout.data_offset);
  }
  for (size_t done = 0; done < n;) {
    const size_t count = std::min(chunk_elements, n - done);
    const size_t bytes = count * element;
    size_t got = 0;
    if (gz) {
      const int r = gzread(gz->file, chunk.data(), static_cast<unsigned>(bytes));
      got = r < 0 ? 0 : static_cast<size_t>(r);
    } else {
      plain.read(chunk.data(), static_cast<std::streamsize>(bytes));
      got = static_cast<size_t>(plain.gcount());
    }
    if (got != bytes) {
      if (gz) {
        int err = 0;
        const char* message = gzerror(gz->file, &err);
        if (err != Z_OK && err != Z_BUF_ERROR) {
          invalid("corrupt gzip stream in " + name_of(path) + ": " + message);
        }
      }
      invalid("truncated data: " + name_of(path) + " ends after " +
              std::to_string(done * element + got) + " of " + std::to_string(n * element) +
              " data bytes");
    }
    const double a = layout.slope, b = layout.inter;
    float* o = decoded.data();
    const bool s = layout.swap;
    switch (layout.datatype) {
      case 2:
        decode_chunk<uint8_t>(chunk.data(), count, s, a, b, o);
        break;
      case 4:
        decode_chunk<int16_t>(chunk.data(), count, s, a, b, o);
        break;
      case 8:
        decode_chunk<int32_t>(chunk.data(), count, s, a, b, o);
        break;
      case 16:
        decode_chunk<float>(chunk.data(), count, s, a, b, o);
        break;
      case 64:
        decode_chunk<double>(chunk.data(), count, s, a, b, o);
        break;
      case 256:
        decode_chunk<int8_t>(chunk.data(), count, s, a, b, o);
        break;
      case 512:
        decode_chunk<uint16_t>(chunk.data(), count, s, a, b, o);
        break;
      case 768:
        decode_chunk<uint32_t>(chunk.data(), count, s, a, b, o);
        break;
      case 1024:
        decode_chunk<int64_t>(chunk.data(), count, s, a, b, o);
        break;
      case 1280:
        decode_chunk<uint64_t>(chunk.data(), count, s, a, b, o);
        break;
      default:
        invalid(name_of(path) + ": unsupported NIfTI datatype");
    }
    out.insert(out.end(), decoded.begin(), decoded.begin() + static_cast<std::ptrdiff_t>(count));
    done += count;
  }
  if (gz) {
    // A stream longer than the header declares is refused after at most kGzipSlackBytes more.
    int64_t extra = 0;
    while (extra <= kGzipSlackBytes) {
      const int r = gzread(gz->file, chunk.data(), static_cast<unsigned>(chunk.size()));
      if (r <= 0) break;
      extra += r;
    }
    if (extra > kGzipSlackBytes) {
      invalid("gzip inflates past its header: " + name_of(path) + " declares " +
              std::to_string(layout.data_offset + static_cast<int64_t>(n * element)) +
              " bytes (header + dims x type) but the stream goes on for more than " +
              std::to_string(kGzipSlackBytes) + " further bytes; refused without inflating it");
    }
  }
}

// --- MetaImage ----------------------------------------------------------------------------------

HeaderFacts preflight_metaimage(const fs::path& path, int64_t max_voxels) {
  const std::string what = name_of(path);
  std::ifstream in(path, std::ios::binary);
  if (!in) invalid("cannot open " + path.string());
  std::vector<std::string> lines;
  const int64_t header_end = read_header_lines(in, path, false, &lines, [](const std::string& l) {
    return lower(trim(l.substr(0, l.find('=')))) == "elementdatafile";
  });

  std::map<std::string, std::string> fields;  // lower-cased key -> value
  for (size_t n = 0; n < lines.size(); ++n) {
    const auto eq = lines[n].find('=');
    const std::string key = eq == std::string::npos ? "" : lower(trim(lines[n].substr(0, eq)));
    const bool plausible_key =
        !key.empty() && std::all_of(key.begin(), key.end(),
                                    [](unsigned char c) { return std::isalnum(c) || c == '_'; });
    if (!plausible_key) {
      if (n == 0) {
        invalid("bad magic: " + what + " is not a MetaImage (its first line is not 'Key = Value')");
      }
      if (trim(lines[n]).empty()) continue;
      invalid(what + ": malformed MetaImage header line " + std::to_string(n + 1));
    }
    fields[key] = trim(lines[n].substr(eq + 1));
  }
  if (lines.empty()) invalid("bad magic: " + what + " is empty");
  auto field = [&](const char* key) -> const std::string* {
    const auto it = fields.find(key);
    return it == fields.end() ? nullptr : &it->second;
  };
  if (header_end < 0 || !field("elementdatafile")) {
    invalid(what + ": MetaImage header has no ElementDataFile line");
  }
  for (const char* key : {"ndims", "dimsize", "elementtype"}) {
    if (!field(key)) invalid(what + ": MetaImage header lacks " + std::string(key));
  }
  const auto ndims = parse_dims(*field("ndims"), what + " NDims");
  if (ndims.size() != 1 || ndims[0] < 1 || ndims[0] > 4) {
    invalid(what + ": NDims must be 1..4, got '" + *field("ndims") + "'");
  }
  const auto dims = parse_dims(*field("dimsize"), what + " DimSize");
  if (static_cast<int64_t>(dims.size()) != ndims[0]) {
    invalid(what + ": DimSize has " + std::to_string(dims.size()) + " values for NDims " +
            std::to_string(ndims[0]));
  }
  check_extra_dims(dims, what);
  const int64_t voxels = checked_voxel_count(dims, max_voxels, what);

  const std::string* spacing_field = field("elementspacing");
  if (!spacing_field) spacing_field = field("elementsize");
  if (spacing_field) {
    auto spacing = parse_numbers(*spacing_field, what + " ElementSpacing");
    spacing.resize(std::min<size_t>(spacing.size(), std::min<size_t>(dims.size(), 3)));
    check_spacing(spacing, what + " (ElementSpacing)");
  }

  const auto type = meta_type(trim(*field("elementtype")));
  if (!type) invalid(what + ": unsupported ElementType '" + *field("elementtype") + "'");
  int64_t channels = 1;
  if (const auto* c = field("elementnumberofchannels")) {
    const auto v = parse_dims(*c, what + " ElementNumberOfChannels");
    channels = v.empty() ? 1 : v[0];
  }
  if (channels != 1) {
    invalid(what + ": " + std::to_string(channels) +
            " channels per voxel; only scalar volumes "
            "are supported");
  }

  auto is_true = [&](const char* key) {
    const auto* v = field(key);
    return v && (lower(*v) == "true" || *v == "1");
  };
  auto is_false = [&](const char* key) {
    const auto* v = field(key);
    return v && (lower(*v) == "false" || *v == "0");
  };
  const bool compressed = is_true("compresseddata");
  const bool ascii = is_false("binarydata");
  const std::string data_file = *field("elementdatafile");
  const int64_t expected = data_bytes(voxels, type->first, what);
  if (!compressed && !ascii) {
    if (lower(data_file) == "local") {
      check_data_bytes(what, expected, size_of(path) - header_end, false);
    } else if (data_file.rfind("LIST", 0) != 0 && data_file.find('%') == std::string::npos) {
      fs::path raw = data_file;
      if (raw.is_relative()) raw = path.parent_path() / raw;
      std::error_code ec;
      if (!fs::is_regular_file(raw, ec)) {
        invalid(what + ": the data file '" + data_file + "' named by ElementDataFile is missing");
      }
      int64_t skip = 0;
      if (const auto* h = field("headersize")) {
        const auto v = parse_dims(*h, what + " HeaderSize");
        skip = v.empty() ? 0 : v[0];
      }
      const int64_t available = size_of(raw) - std::max<int64_t>(skip, 0);
      check_data_bytes(what + " (data file " + raw.filename().string() + ")", expected, available,
                       skip >= 0);
    }
  }
  return {type->second, voxels, {}};
}

// --- NRRD ---------------------------------------------------------------------------------------

HeaderFacts preflight_nrrd(const fs::path& path, int64_t max_voxels) {
  const std::string what = name_of(path);
  if (read_prefix(path, 7) != "NRRD000") {
    invalid("bad magic: " + what + " does not start with 'NRRD000'");
  }
  std::ifstream in(path, std::ios::binary);
  if (!in) invalid("cannot open " + path.string());
  std::vector<std::string> lines;
  int64_t header_end =
      read_header_lines(in, path, true, &lines, [](const std::string&) { return false; });
  const bool attached_end_seen = header_end >= 0;

  std::map<std::string, std::string> fields;
  for (size_t n = 1; n < lines.size(); ++n) {
    const std::string& line = lines[n];
    if (line.empty() || line[0] == '#') continue;
    if (line.find(":=") != std::string::npos) continue;  // key/value pairs
    const auto colon = line.find(": ");
    if (colon == std::string::npos)
      invalid(what + ": malformed NRRD field line " + std::to_string(n + 1) + " '" + line + "'");
    fields[lower(trim(line.substr(0, colon)))] = trim(line.substr(colon + 2));
  }
  auto field = [&](std::initializer_list<const char*> keys) -> const std::string* {
    for (const char* key : keys) {
      const auto it = fields.find(key);
      if (it != fields.end()) return &it->second;
    }
    return nullptr;
  };
  for (const char* key : {"dimension", "sizes", "type", "encoding"}) {
    if (!field({key})) invalid(what + ": NRRD header lacks the '" + std::string(key) + "' field");
  }
  const auto dimension = parse_dims(*field({"dimension"}), what + " dimension");
  const auto sizes = parse_dims(*field({"sizes"}), what + " sizes");
  if (dimension.size() != 1 || static_cast<int64_t>(sizes.size()) != dimension[0]) {
    invalid(what + ": 'sizes' has " + std::to_string(sizes.size()) + " values for dimension " +
            *field({"dimension"}));
  }
  const int64_t voxels = checked_voxel_count(sizes, max_voxels, what);
  if (const auto* s = field({"spacings"})) {
    const auto spacings = parse_numbers(*s, what + " spacings");
    for (size_t i = 0; i < spacings.size(); ++i) {
      // NaN marks an axis without spacing in NRRD; any number given must be positive.
      if (!std::isnan(spacings[i]) && (!std::isfinite(spacings[i]) || spacings[i] <= 0)) {
        check_spacing({spacings[i]}, what + " (spacings, axis " + std::to_string(i) + ")");
      }
    }
  }
  if (const auto* d = field({"space directions"})) {
    size_t axis = 0;
    for (size_t open = d->find('('); open != std::string::npos; open = d->find('(', open + 1)) {
      const auto close = d->find(')', open);
      if (close == std::string::npos) invalid(what + ": malformed 'space directions'");
      std::string vec = d->substr(open + 1, close - open - 1);
      std::replace(vec.begin(), vec.end(), ',', ' ');
      double norm2 = 0;
      for (double c : parse_numbers(vec, what + " space directions")) norm2 += c * c;
      check_spacing({std::sqrt(norm2)}, what + " (space direction " + std::to_string(axis) + ")");
      ++axis;
    }
  }
  const auto type = nrrd_type(*field({"type"}));
  if (!type) invalid(what + ": unsupported NRRD type '" + *field({"type"}) + "'");

  const std::string encoding = lower(*field({"encoding"}));
  if (encoding != "raw")
    return {type->second, voxels, {}};  // compressed or text: no size to compare
  const int64_t expected = data_bytes(voxels, type->first, what);
  int64_t byte_skip = 0;
  if (const auto* b = field({"byte skip", "byteskip"})) {
    const auto v = parse_dims(*b, what + " byte skip");
    byte_skip = v.empty() ? 0 : v[0];
  }
  int64_t line_skip = 0;
  if (const auto* l = field({"line skip", "lineskip"})) {
    const auto v = parse_dims(*l, what + " line skip");
    line_skip = v.empty() ? 0 : v[0];
  }
  if (byte_skip < 0 || line_skip > 0) return {type->second, voxels, {}};  // data position not fixed
  if (const auto* f = field({"data file", "datafile"})) {
    if (f->rfind("LIST", 0) == 0 || split_ws(*f).size() > 1) return {type->second, voxels, {}};
    fs::path raw = *f;
    if (raw.is_relative()) raw = path.parent_path() / raw;
    std::error_code ec;
    if (!fs::is_regular_file(raw, ec)) {
      invalid(what + ": the data file '" + *f + "' named by 'data file' is missing");
    }
    check_data_bytes(what + " (data file " + raw.filename().string() + ")", expected,
                     size_of(raw) - byte_skip, true);
  } else {
    if (!attached_end_seen) header_end = size_of(path);
    check_data_bytes(what, expected, size_of(path) - header_end - byte_skip, false);
  }
  return {type->second, voxels, {}};
}

// --- legacy VTK ---------------------------------------------------------------------------------

HeaderFacts preflight_vtk(const fs::path& path, int64_t max_voxels) {
  const std::string what = name_of(path);
  std::ifstream in(path, std::ios::binary);
  if (!in) invalid("cannot open " + path.string());
  std::string line;
  std::getline(in, line);
  if (!line.starts_with("# vtk DataFile Version")) {
    invalid("bad magic: " + what + " does not start with '# vtk DataFile Version'");
  }
  std::vector<int64_t> dims;
  std::string pixel_type;
  bool dataset_seen = false;
  for (int n = 0; n < 64 && std::getline(in, line); ++n) {
    const auto tokens = split_ws(line);
    if (tokens.empty() || n == 0) continue;  // n == 0: the title line
    const std::string key = lower(tokens[0]);
    const std::string rest = line.substr(line.find(tokens[0]) + tokens[0].size());
    if (key == "dataset") {
      dataset_seen = true;
      if (tokens.size() < 2 || lower(tokens[1]) != "structured_points") {
        invalid(what + ": legacy VTK DATASET " + (tokens.size() > 1 ? tokens[1] : "") +
                " is not supported (only STRUCTURED_POINTS)");
      }
    } else if (key == "dimensions") {
      dims = parse_dims(rest, what + " DIMENSIONS");
      if (dims.size() != 3) invalid(what + ": DIMENSIONS needs 3 values");
    } else if (key == "spacing" || key == "aspect_ratio") {
      const auto spacing = parse_numbers(rest, what + " SPACING");
      if (spacing.size() != 3) invalid(what + ": SPACING needs 3 values");
      check_spacing(spacing, what + " (SPACING)");
    } else if (key == "scalars") {
      if (tokens.size() >= 3) pixel_type = lower(tokens[2]);
      break;
    }
  }
  if (!dataset_seen) invalid(what + ": legacy VTK file has no DATASET line");
  if (dims.empty()) invalid(what + ": legacy VTK file has no DIMENSIONS line");
  const int64_t voxels = checked_voxel_count(dims, max_voxels, what);
  static const std::map<std::string, std::string> kTypes = {{"unsigned_char", "unsigned_char"},
                                                            {"char", "char"},
                                                            {"unsigned_short", "unsigned_short"},
                                                            {"short", "short"},
                                                            {"unsigned_int", "unsigned_int"},
                                                            {"int", "int"},
                                                            {"unsigned_long", "unsigned_long"},
                                                            {"long", "long"},
                                                            {"float", "float"},
                                                            {"double", "double"}};
  const auto it = kTypes.find(pixel_type);
  return {it == kTypes.end() ? std::string{} : it->second, voxels, {}};
}

}  // namespace angiomesh::volume::detail
