#include "angiomesh/util/error.h"

namespace angiomesh {

std::string_view to_string(ErrorCode code) {
  switch (code) {
    case ErrorCode::kInvalidInput: return "INVALID_INPUT";
    case ErrorCode::kNotFound: return "NOT_FOUND";
    case ErrorCode::kResourceExhausted: return "RESOURCE_EXHAUSTED";
    case ErrorCode::kCancelled: return "CANCELLED";
    case ErrorCode::kFailedPrecondition: return "FAILED_PRECONDITION";
    case ErrorCode::kInternal: return "INTERNAL";
  }
  return "INTERNAL";
}

Error::Error(ErrorCode code, std::string stage, const std::string& message)
    : std::runtime_error(stage.empty() ? message : stage + ": " + message),
      code_(code),
      stage_(std::move(stage)),
      message_(message) {}

}  // namespace angiomesh
