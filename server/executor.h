#pragma once
// A fixed pool of threads for the blocking work the gRPC reactors hand over (disk writes, fsync,
// store reads, mesh conversion). Tasks run in FIFO order; post() never blocks.
#include <condition_variable>
#include <deque>
#include <functional>
#include <mutex>
#include <thread>
#include <vector>

namespace angiomesh::server {

class Executor {
 public:
  explicit Executor(int threads);
  ~Executor();  // runs the tasks already posted, then joins
  Executor(const Executor&) = delete;
  Executor& operator=(const Executor&) = delete;
  void post(std::function<void()> task);

 private:
  void loop();
  std::mutex mutex_;
  std::condition_variable cv_;
  std::deque<std::function<void()>> tasks_;
  bool stopping_ = false;
  std::vector<std::thread> threads_;
};

}  // namespace angiomesh::server
