#pragma once
// The entry points' allocator: gperftools' tcmalloc (linked into angiomesh, angiomesh-server and
// angiomesh-bench through angiomesh::allocator; the libraries and the other tests keep glibc's),
// with the memory it takes from the kernel on transparent huge pages.
//
// Why: the stages allocate and free millions of small blocks (CGAL's remeshing keeps its short
// and long edges in boost bimaps, a tree node per edge; OpenMesh and the segmentation build
// per-element vectors) besides arrays of hundreds of MiB. glibc spent 5–8 % of the AVM job's
// conditioning in malloc, free and malloc_consolidate; tcmalloc's per-thread caches do not.
// Measured on AVM.nii.gz (stage seconds, median of 3 whole jobs each, alternated on the same
// 2-core VM; the same meshes byte for byte): conditioning 6.52 → 5.10 s, skeleton 5.58 → 4.25 s,
// isosurface 0.43 → 0.26 s, segmentation 0.31 → 0.21 s, junctions within noise; peak RSS
// unchanged (1.09 GiB).
//
// Huge pages: on the VMs measured a fresh 4 KiB page costs 5–10 µs to fault in, and the stages
// fill arrays of tens to hundreds of MiB right after allocating them. `tune_allocator` wraps
// tcmalloc's system allocator so every region it maps is advised MADV_HUGEPAGE (the kernel's THP
// mode "madvise", Debian's default; a no-op where THP is off): one 2 MiB fault instead of 512.
// Without it the volume-sized stages were slower under tcmalloc than under glibc with THP
// (AVM isosurface 0.46 against 0.36 s). (Before tcmalloc, the same came from glibc's tunables
// hugetlb=1, mmap_threshold 32 MiB and trim_threshold 1 GiB, set by re-executing the program.)
//
// ANGIOMESH_DEFAULT_MALLOC (set to anything) leaves tcmalloc as it is, without huge pages.
// tests/allocator_test links it the same way and checks both (malloc is tcmalloc; a fresh 96 MiB
// block lies on huge pages after tune_allocator, and on none without it).
namespace angiomesh {

// Call first thing in main(), before any thread starts.
void tune_allocator();

}  // namespace angiomesh
