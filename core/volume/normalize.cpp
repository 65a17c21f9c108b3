// Intensity normalisation: a robust percentile window (or an explicit one) mapped to [0,1].
#include "angiomesh/util/error.h"
#include "angiomesh/volume/internal.h"
#include "angiomesh/volume/io.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cmath>
#include <limits>

namespace angiomesh::volume {
namespace {

using detail::kStage;

[[noreturn]] void invalid(const std::string& message) {
  throw InvalidInput(kStage, message);
}

// Exact order statistics without sorting or copying the data: a histogram with per-bin exact
// min/max narrows each requested rank to one bin; a bin holding a single value (the common case,
// e.g. a zeroed background) answers at once, a small bin is finished with nth_element, a large one
// is refined by another pass over its value range. Binning is monotonic, so the values of one bin
// are exactly those inside [bin min, bin max]. One pass of ~20-50 ms answers a 20M-voxel volume.
constexpr int kBins = 1 << 16;
constexpr int64_t kCollect = 1 << 16;  // a bin this small is finished with nth_element

struct Histogram {
  std::vector<int64_t> count = std::vector<int64_t>(kBins, 0);
  std::vector<float> min = std::vector<float>(kBins, std::numeric_limits<float>::infinity());
  std::vector<float> max = std::vector<float>(kBins, -std::numeric_limits<float>::infinity());
};

Histogram histogram(const std::vector<float>& data, float lo, float hi) {
  Histogram h;
  const double scale = kBins / (static_cast<double>(hi) - lo);
  for (const float v : data) {
    if (v < lo || v > hi) continue;
    const int b = std::min(static_cast<int>((static_cast<double>(v) - lo) * scale), kBins - 1);
    ++h.count[b];
    h.min[b] = std::min(h.min[b], v);
    h.max[b] = std::max(h.max[b], v);
  }
  return h;
}

// The bin of rank k given `below` values under the histogram's range; adds the counts of the bins
// before it to below.
int bin_of_rank(const Histogram& h, int64_t k, int64_t* below) {
  int b = 0;
  while (b < kBins - 1 && *below + h.count[b] <= k) *below += h.count[b++];
  return b;
}

// The k-th smallest value (0-based), known to lie in [lo, hi] with `below` values under lo.
double kth_in_range(const std::vector<float>& data, int64_t k, float lo, float hi, int64_t below) {
  for (int pass = 0;; ++pass) {
    if (lo == hi) return lo;
    const Histogram h = histogram(data, lo, hi);
    const int b = bin_of_rank(h, k, &below);
    if (h.min[b] == h.max[b]) return h.min[b];
    if (h.count[b] <= kCollect || pass >= 8) {
      std::vector<float> values;
      values.reserve(static_cast<size_t>(h.count[b]));
      for (const float v : data) {
        if (v >= h.min[b] && v <= h.max[b]) values.push_back(v);
      }
      const auto nth = values.begin() + (k - below);
      std::nth_element(values.begin(), nth, values.end());
      return *nth;
    }
    lo = h.min[b];
    hi = h.max[b];
  }
}

// Percentiles q in [0,100] with linear interpolation between ranks (numpy's default).
std::vector<double> percentiles(const std::vector<float>& data, const std::vector<double>& qs,
                                float lo, float hi) {
  const Histogram top = histogram(data, lo, hi);
  auto kth = [&](int64_t k) {
    int64_t below = 0;
    const int b = bin_of_rank(top, k, &below);
    if (top.min[b] == top.max[b]) return static_cast<double>(top.min[b]);
    return kth_in_range(data, k, top.min[b], top.max[b], below);
  };
  std::vector<double> out;
  const auto n = static_cast<int64_t>(data.size());
  for (const double q : qs) {
    const double rank = q / 100.0 * static_cast<double>(n - 1);
    const auto r0 = static_cast<int64_t>(std::floor(rank));
    const double frac = rank - static_cast<double>(r0);
    const double v0 = kth(r0);
    out.push_back(frac == 0 || r0 + 1 >= n ? v0 : v0 + frac * (kth(r0 + 1) - v0));
  }
  return out;
}

}  // namespace

NormalizeResult normalize(Volume& volume, const NormalizeOptions& options) {
  if (volume.data.empty()) invalid("normalize: the volume is empty");
  float lo = std::numeric_limits<float>::infinity();
  float hi = -std::numeric_limits<float>::infinity();
  for (const float v : volume.data) {
    if (!std::isfinite(v)) invalid("normalize: the volume holds NaN or Inf intensities");
    lo = std::min(lo, v);
    hi = std::max(hi, v);
  }
  if (lo == hi) {
    invalid("normalize: the image is constant (every voxel is " + std::to_string(lo) +
            "); no intensity window can be formed");
  }

  NormalizeResult result;
  if (options.window_high > options.window_low) {
    if (!std::isfinite(options.window_low) || !std::isfinite(options.window_high)) {
      invalid("normalize: the explicit window is not finite");
    }
    result.low = options.window_low;
    result.high = options.window_high;
  } else {
    const double pl = options.percentile_low, ph = options.percentile_high;
    if (!(pl >= 0 && ph <= 100 && pl < ph)) {
      invalid("normalize: percentiles must satisfy 0 <= low < high <= 100, got " +
              std::to_string(pl) + " and " + std::to_string(ph));
    }
    const auto window = percentiles(volume.data, {pl, ph}, lo, hi);
    result.low = window[0];
    result.high = window[1];
    if (result.high <= result.low) {
      // Mostly-constant images (e.g. a zeroed background over 99.5 % of the voxels) collapse the
      // percentile window; the full range is the robust choice left.
      spdlog::warn(
          "normalize: percentile window [{}, {}] has zero width; using the full range "
          "[{}, {}]",
          result.low, result.high, lo, hi);
      result.low = lo;
      result.high = hi;
    }
  }
  const double scale = 1.0 / (result.high - result.low);
  const double low = result.low;
  for (float& v : volume.data) {
    v = static_cast<float>(std::clamp((static_cast<double>(v) - low) * scale, 0.0, 1.0));
  }
  return result;
}

}  // namespace angiomesh::volume
