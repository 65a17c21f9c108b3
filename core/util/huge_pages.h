#pragma once
// Transparent huge pages for large arrays that are filled right after they are allocated. On the
// virtual machines measured the first touch of a 4 KiB page costs 5–10 µs, and the stages fill
// arrays of tens to hundreds of MB (volume-sized level-set arrays, the conditioning's halfedge
// arrays, a 1.2M-triangle TriangleTree: ~100k faults, about a CPU second per stage); one 2 MiB
// fault replaces 512 of them. madvise(MADV_HUGEPAGE) applies with the kernel's THP mode "madvise"
// (Debian's default) and is a no-op where THP is off.
#include <sys/mman.h>

#include <cstddef>
#include <cstdint>
#include <vector>

namespace angiomesh {

// Asks for huge pages on the whole 2 MiB pages inside [data, data + bytes).
inline void advise_huge_pages(void* data, size_t bytes) {
  constexpr uintptr_t kHuge = uintptr_t{2} << 20;
  const uintptr_t begin = (reinterpret_cast<uintptr_t>(data) + kHuge - 1) & ~(kHuge - 1);
  const uintptr_t end = (reinterpret_cast<uintptr_t>(data) + bytes) & ~(kHuge - 1);
  if (end > begin) madvise(reinterpret_cast<void*>(begin), end - begin, MADV_HUGEPAGE);
}

// v.reserve(n) for an empty v, the new storage advised before anything touches it (reserve maps
// fresh memory; the fill that follows faults it in).
template <class T>
void reserve_in_huge_pages(std::vector<T>& v, size_t n) {
  v.reserve(n);
  advise_huge_pages(v.data(), n * sizeof(T));
}

}  // namespace angiomesh
