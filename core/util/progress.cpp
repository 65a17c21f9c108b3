#include "angiomesh/util/progress.h"

#include "angiomesh/util/error.h"

namespace angiomesh {

void CancelToken::throw_if_cancelled(std::string_view stage) const {
  if (cancelled()) throw Cancelled(std::string(stage));
}

}  // namespace angiomesh
