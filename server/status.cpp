#include "status.h"

#include "errors.h"

namespace angiomesh::server {

grpc::Status to_status(const Error& error) {
  grpc::StatusCode code = grpc::StatusCode::INTERNAL;
  switch (error.code()) {
    case ErrorCode::kInvalidInput: code = grpc::StatusCode::INVALID_ARGUMENT; break;
    case ErrorCode::kNotFound: code = grpc::StatusCode::NOT_FOUND; break;
    case ErrorCode::kResourceExhausted: code = grpc::StatusCode::RESOURCE_EXHAUSTED; break;
    case ErrorCode::kCancelled: code = grpc::StatusCode::CANCELLED; break;
    case ErrorCode::kFailedPrecondition: code = grpc::StatusCode::FAILED_PRECONDITION; break;
    case ErrorCode::kInternal: code = grpc::StatusCode::INTERNAL; break;
  }
  const std::string text =
      error.stage().empty() ? error.message() : error.stage() + ": " + error.message();
  return {code, text};
}

grpc::Status to_status(const std::exception& error) {
  if (const auto* e = dynamic_cast<const Error*>(&error)) return to_status(*e);
  if (dynamic_cast<const Unauthenticated*>(&error))
    return {grpc::StatusCode::UNAUTHENTICATED, error.what()};
  if (dynamic_cast<const PermissionDenied*>(&error))
    return {grpc::StatusCode::PERMISSION_DENIED, error.what()};
  return {grpc::StatusCode::INTERNAL, std::string("internal error: ") + error.what()};
}

grpc::Status to_status(const std::exception_ptr& error) {
  if (!error) return grpc::Status::OK;
  try {
    std::rethrow_exception(error);
  } catch (const std::exception& e) {
    return to_status(e);
  } catch (...) {
    return {grpc::StatusCode::INTERNAL, "internal error"};
  }
}

}  // namespace angiomesh::server
