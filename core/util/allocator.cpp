// angiomesh::tune_allocator (core/util/allocator.h).
#include "angiomesh/util/allocator.h"

#include <cstdlib>
#include <unistd.h>

namespace angiomesh {

void tune_allocator(char** argv) {
  if (std::getenv("GLIBC_TUNABLES") != nullptr || std::getenv("ANGIOMESH_DEFAULT_MALLOC") != nullptr)
    return;
  if (setenv("GLIBC_TUNABLES",
             "glibc.malloc.hugetlb=1:glibc.malloc.mmap_threshold=33554432:"
             "glibc.malloc.trim_threshold=1073741824",
             0) != 0)
    return;
  execv("/proc/self/exe", argv);
  unsetenv("GLIBC_TUNABLES");  // exec failed: go on with the defaults, and say nothing to children
}

}  // namespace angiomesh
