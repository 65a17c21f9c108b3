#pragma once
// The one place where angiomesh errors become gRPC statuses (DESIGN §2 Errors).
#include "angiomesh/util/error.h"

#include <grpcpp/support/status.h>

#include <exception>
#include <string>

namespace angiomesh::server {

// Maps ErrorCode to grpc::StatusCode: kInvalidInput → INVALID_ARGUMENT, kNotFound → NOT_FOUND,
// kResourceExhausted → RESOURCE_EXHAUSTED, kCancelled → CANCELLED, kFailedPrecondition →
// FAILED_PRECONDITION, kInternal → INTERNAL. The message is "<stage>: <message>".
grpc::Status to_status(const Error& error);
// Any exception: angiomesh::Error as above, Unauthenticated → UNAUTHENTICATED,
// PermissionDenied → PERMISSION_DENIED (errors.h), anything else INTERNAL.
grpc::Status to_status(const std::exception& error);
grpc::Status to_status(const std::exception_ptr& error);  // null → OK

}  // namespace angiomesh::server
