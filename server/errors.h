#pragma once
// Service-level errors with no core ErrorCode; status.cpp maps them with the core ones.
#include <stdexcept>

namespace angiomesh::server {

// The call carries no valid bearer token (UNAUTHENTICATED).
class Unauthenticated : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// The caller asked for a job of another tenant (PERMISSION_DENIED).
class PermissionDenied : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

}  // namespace angiomesh::server
