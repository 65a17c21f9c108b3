#pragma once
// glibc's allocator, tuned for this workload: the stages allocate and free hundreds of MiB in
// large blocks (CGAL remeshing, the skeleton's contraction, volume-sized arrays), and with the
// defaults glibc returns them to the kernel (blocks ≥ 128 KiB–32 MiB are mmapped and unmapped,
// the heap top is trimmed) so every stage faults its memory in again, 4 KiB at a time. On the VMs
// measured here a fresh page costs ~5 µs, so that is seconds per job. Transparent huge pages
// (glibc.malloc.hugetlb=1, the kernel in "madvise" mode) and keeping freed memory in the heap
// (mmap_threshold 32 MiB, trim_threshold 1 GiB) took the paper-scale job from 18.8 to 13.9 s and
// AVM from 23.6 to 17.7 s, with bit-identical meshes, for 20 MiB more peak memory.
//
// glibc reads its tunables only at process start (GLIBC_TUNABLES), so `tune_allocator` execs the
// program once more with them set. It does nothing when GLIBC_TUNABLES is already set (the
// user's choice wins, and the second start sees it), when ANGIOMESH_DEFAULT_MALLOC is set, or when
// the exec fails (the program then simply runs with glibc's defaults).
namespace angiomesh {

// Call first thing in main(); returns only if the process keeps its allocator settings.
void tune_allocator(char** argv);

}  // namespace angiomesh
