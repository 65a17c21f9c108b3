// angiomesh::tune_allocator (core/util/allocator.h).
#include "angiomesh/util/allocator.h"

#include "angiomesh/util/huge_pages.h"

#include <gperftools/malloc_extension.h>

#include <cstdlib>

namespace angiomesh {
namespace {

// tcmalloc's own system allocator, each region it returns advised for huge pages before anything
// touches it (the whole 2 MiB pages inside it).
class HugePageSystemAllocator final : public SysAllocator {
 public:
  explicit HugePageSystemAllocator(SysAllocator* next) : next_(next) {}

  void* Alloc(size_t size, size_t* actual_size, size_t alignment) override {
    void* p = next_->Alloc(size, actual_size, alignment);
    if (p != nullptr) advise_huge_pages(p, actual_size != nullptr ? *actual_size : size);
    return p;
  }

 private:
  SysAllocator* next_;
};

}  // namespace

void tune_allocator() {
  if (std::getenv("ANGIOMESH_DEFAULT_MALLOC") != nullptr) return;
  MallocExtension* tcmalloc = MallocExtension::instance();
  SysAllocator* own = tcmalloc->GetSystemAllocator();
  if (own == nullptr) return;  // not tcmalloc (its default extension has no system allocator)
  static HugePageSystemAllocator huge(own);
  tcmalloc->SetSystemAllocator(&huge);
}

}  // namespace angiomesh
