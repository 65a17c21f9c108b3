// core/util: typed errors, cancellation, lazily zeroed arrays.
#include "angiomesh/util/error.h"
#include "angiomesh/util/progress.h"
#include "angiomesh/util/zeroed_array.h"

#include <gtest/gtest.h>

namespace angiomesh {
namespace {

TEST(ErrorTest, CarriesCodeStageAndMessage) {
  const InvalidInput e("volume", "spacing is zero");
  EXPECT_EQ(e.code(), ErrorCode::kInvalidInput);
  EXPECT_EQ(e.stage(), "volume");
  EXPECT_EQ(e.message(), "spacing is zero");
  EXPECT_STREQ(e.what(), "volume: spacing is zero") << "what() names the stage first";
  EXPECT_EQ(to_string(ResourceExhausted("x", "y").code()), "RESOURCE_EXHAUSTED");
}

TEST(CancelTokenTest, CopiesShareOneFlagAndThrowCancelled) {
  CancelToken a;
  const CancelToken b = a;
  EXPECT_NO_THROW(b.throw_if_cancelled("levelset"));
  a.cancel();
  EXPECT_TRUE(b.cancelled()) << "a copy sees the cancellation";
  try {
    b.throw_if_cancelled("levelset");
    FAIL() << "no exception after cancel()";
  } catch (const Cancelled& e) {
    EXPECT_EQ(e.stage(), "levelset");
    EXPECT_EQ(e.code(), ErrorCode::kCancelled);
  }
}

TEST(ZeroedArrayTest, StartsZeroAndMovesOwnership) {
  ZeroedArray<float> a(1 << 20);
  for (size_t n = 0; n < a.size(); n += 4099) EXPECT_EQ(a[n], 0.f);
  a[7] = 3.f;
  ZeroedArray<float> b = std::move(a);
  EXPECT_EQ(b.size(), size_t{1} << 20);
  EXPECT_EQ(b[7], 3.f);
  EXPECT_EQ(a.data(), nullptr) << "the moved-from array owns nothing";
}

}  // namespace
}  // namespace angiomesh
