#pragma once
// Typed errors of angiomesh's core. Every error that leaves a stage is an angiomesh::Error (or one
// of its subclasses) carrying a code, the stage that raised it and a message naming what was wrong.
// The server maps ErrorCode to grpc::StatusCode in exactly one place (server/status.cpp); the CLI
// maps it to exit codes (2 bad input, 1 internal).
#include <stdexcept>
#include <string>
#include <string_view>

namespace angiomesh {

enum class ErrorCode {
  kInvalidInput,       // the caller's input is malformed or out of range
  kNotFound,           // a named thing (file, series, job) does not exist
  kResourceExhausted,  // a configured limit (voxels, bytes, queue) would be exceeded
  kCancelled,          // the cancellation token fired
  kFailedPrecondition, // valid input in the wrong state (e.g. a stage's invariant broken upstream)
  kInternal,           // a bug or a dependency failure; never the caller's fault
};

std::string_view to_string(ErrorCode code);

class Error : public std::runtime_error {
 public:
  Error(ErrorCode code, std::string stage, const std::string& message);
  ErrorCode code() const noexcept { return code_; }
  const std::string& stage() const noexcept { return stage_; }
  const std::string& message() const noexcept { return message_; }

 private:
  ErrorCode code_;
  std::string stage_;
  std::string message_;
};

// Malformed or out-of-range input: the message names the field, byte offset or value.
class InvalidInput : public Error {
 public:
  InvalidInput(std::string stage, const std::string& message)
      : Error(ErrorCode::kInvalidInput, std::move(stage), message) {}
};

class ResourceExhausted : public Error {
 public:
  ResourceExhausted(std::string stage, const std::string& message)
      : Error(ErrorCode::kResourceExhausted, std::move(stage), message) {}
};

class Cancelled : public Error {
 public:
  explicit Cancelled(std::string stage)
      : Error(ErrorCode::kCancelled, std::move(stage), "cancelled") {}
};

class InternalError : public Error {
 public:
  InternalError(std::string stage, const std::string& message)
      : Error(ErrorCode::kInternal, std::move(stage), message) {}
};

}  // namespace angiomesh
