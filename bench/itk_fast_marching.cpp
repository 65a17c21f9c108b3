#include "itk_fast_marching.h"

#include <itkFastMarchingImageFilterBase.h>
#include <itkFastMarchingNumberOfElementsStoppingCriterion.h>
#include <itkFastMarchingThresholdStoppingCriterion.h>
#include <itkImage.h>
#include <itkImageRegionConstIterator.h>
#include <algorithm>
#include <chrono>
#include <time.h>

namespace angiomesh::bench {

ItkFastMarchingResult itk_fast_marching(const std::array<int64_t, 3>& dims,
                                        const std::array<double, 3>& voxel_spacing,
                                        const std::vector<float>& normalized,
                                        const std::vector<std::array<int, 3>>& seeds,
                                        double stopping_value, double cost_min,
                                        int64_t target_alive) {
  using Image = itk::Image<float, 3>;
  auto speed = Image::New();
  Image::RegionType region;
  Image::SizeType size;
  Image::SpacingType spacing;
  for (unsigned a = 0; a < 3; ++a) {
    size[a] = static_cast<itk::SizeValueType>(dims[a]);
    spacing[a] = voxel_spacing[a];
  }
  region.SetSize(size);
  speed->SetRegions(region);
  speed->SetSpacing(spacing);
  speed->Allocate();
  float* buffer = speed->GetBufferPointer();
  for (size_t n = 0; n < normalized.size(); ++n) {
    const double c = std::max((1.0 - normalized[n]) * (1.0 - normalized[n]), cost_min);
    buffer[n] = static_cast<float>(1.0 / c);
  }
  using FastMarching = itk::FastMarchingImageFilterBase<Image, Image>;
  auto fm = FastMarching::New();
  fm->SetInput(speed);
  auto trial = FastMarching::NodePairContainerType::New();
  for (const auto& s : seeds) {
    Image::IndexType index;
    for (unsigned a = 0; a < 3; ++a) index[a] = s[a];
    trial->push_back(FastMarching::NodePairType(index, 0.0));
  }
  fm->SetTrialPoints(trial);
  if (target_alive > 0) {
    using Criterion = itk::FastMarchingNumberOfElementsStoppingCriterion<Image, Image>;
    auto criterion = Criterion::New();
    criterion->SetTargetNumberOfElements(static_cast<itk::IdentifierType>(target_alive));
    fm->SetStoppingCriterion(criterion);
  } else {
    using Criterion = itk::FastMarchingThresholdStoppingCriterion<Image, Image>;
    auto criterion = Criterion::New();
    criterion->SetThreshold(stopping_value);
    fm->SetStoppingCriterion(criterion);
  }
  fm->SetTopologyCheck(FastMarching::Strict);
  timespec c0{}, c1{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &c0);
  const auto start = std::chrono::steady_clock::now();
  fm->Update();
  ItkFastMarchingResult r;
  r.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &c1);
  r.cpu_seconds = double(c1.tv_sec - c0.tv_sec) + 1e-9 * double(c1.tv_nsec - c0.tv_nsec);
  const float* out = fm->GetOutput()->GetBufferPointer();
  const unsigned char* label = fm->GetLabelImage()->GetBufferPointer();
  for (size_t n = 0; n < normalized.size(); ++n) {
    r.reached += out[n] <= stopping_value;
    r.alive += label[n] == FastMarching::Traits::Alive;
  }
  return r;
}

}  // namespace angiomesh::bench
