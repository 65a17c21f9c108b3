#pragma once
// Progress reporting and cooperative cancellation shared by every stage.
#include <atomic>
#include <functional>
#include <memory>
#include <string>
#include <string_view>

namespace angiomesh {

// Called by a stage with its own progress in [0,1] and a short human message. Must be cheap and
// thread-safe; stages call it at most every few milliseconds.
using ProgressFn = std::function<void(double fraction, std::string_view message)>;

// Shared cancellation flag. Copies share the same state. Stages poll `throw_if_cancelled` inside
// their loops so that cancellation takes effect in well under a second.
class CancelToken {
 public:
  CancelToken() : flag_(std::make_shared<std::atomic<bool>>(false)) {}
  void cancel() const noexcept { flag_->store(true, std::memory_order_relaxed); }
  bool cancelled() const noexcept { return flag_->load(std::memory_order_relaxed); }
  // Throws angiomesh::Cancelled(stage) once cancel() was called.
  void throw_if_cancelled(std::string_view stage) const;

 private:
  std::shared_ptr<std::atomic<bool>> flag_;
};

// What every stage receives besides its input and options.
struct StageContext {
  ProgressFn progress = [](double, std::string_view) {};
  CancelToken cancel;
  int threads = 0;  // worker threads a stage may use; 0 = hardware concurrency
};

}  // namespace angiomesh
