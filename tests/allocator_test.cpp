// The entry points' allocator (core/util/allocator.h): this test binary links angiomesh::allocator
// as they do, so malloc is tcmalloc's, and after tune_allocator() the memory tcmalloc maps is on
// transparent huge pages wherever the kernel offers them ("madvise" or "always" mode).
#include "angiomesh/util/allocator.h"

#include <gperftools/malloc_extension.h>
#include <gtest/gtest.h>

#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <memory>
#include <sstream>
#include <string>

namespace angiomesh {
namespace {

std::string transparent_huge_page_mode() {
  std::ifstream in("/sys/kernel/mm/transparent_hugepage/enabled");
  std::string line;
  std::getline(in, line);
  const auto open = line.find('['), close = line.find(']');
  return open == std::string::npos || close == std::string::npos
             ? std::string()
             : line.substr(open + 1, close - open - 1);
}

// AnonHugePages (kB) of the mapping of /proc/self/smaps that contains `address`; -1 if none.
int64_t huge_kb_of_mapping_at(const void* address) {
  const auto a = reinterpret_cast<uintptr_t>(address);
  std::ifstream in("/proc/self/smaps");
  std::string line;
  bool inside = false;
  while (std::getline(in, line)) {
    uintptr_t lo = 0, hi = 0;
    char dash = 0;
    std::istringstream head(line);
    if (head >> std::hex >> lo >> dash >> hi && dash == '-') {
      inside = lo <= a && a < hi;
      continue;
    }
    if (inside && line.rfind("AnonHugePages:", 0) == 0)
      return std::strtoll(line.c_str() + std::strlen("AnonHugePages:"), nullptr, 10);
  }
  return -1;
}

TEST(AllocatorTest, MallocIsTcmalloc) {
  size_t allocated = 0;
  EXPECT_TRUE(MallocExtension::instance()->GetNumericProperty("generic.current_allocated_bytes",
                                                              &allocated))
      << "malloc is not tcmalloc's: angiomesh::allocator is not linked first";
  EXPECT_GT(allocated, 0u);
}

TEST(AllocatorTest, LargeBlocksLieOnHugePagesAfterTuning) {
  const std::string mode = transparent_huge_page_mode();
  if (mode != "madvise" && mode != "always")
    GTEST_SKIP() << "transparent huge pages are '" << mode << "' on this machine";
  tune_allocator();
  constexpr size_t kBytes = size_t{96} << 20;  // fresh memory: more than tcmalloc holds yet
  std::unique_ptr<char[]> block(new char[kBytes]);
  std::memset(block.get(), 1, kBytes);
  const int64_t huge_kb = huge_kb_of_mapping_at(block.get() + kBytes / 2);
  ASSERT_GE(huge_kb, 0) << "no mapping holds the block";
  // Without the advice (mode "madvise") a fresh mapping gets no huge page at all.
  EXPECT_GE(huge_kb, 2048) << "the 96 MiB block has no huge page";
}

}  // namespace
}  // namespace angiomesh
