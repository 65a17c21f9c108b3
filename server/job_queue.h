#pragma once
// The job queue (STYLE 11): schedules the jobs of a JobStore on worker threads, runs the pipeline,
// records events and artifacts, and fans events out to watchers.
//
// Lifecycle: construct → start() (recovers interrupted jobs, starts workers) → submit / cancel /
// remove / get / subscribe from any thread → stop(deadline) (drain) → destroy.
// Ownership: submit() takes the job's upload, already durable under blob_dir()/<job id>/; on
// success the job owns that folder and remove() deletes it; when submit() throws, or returns an
// existing job (idempotent resubmit), the folder is removed before it returns.
// A Subscription is owned by its watcher (shared_ptr); dropping or close()ing it never affects
// the job. Each subscription buffers at most `subscriber_buffer` events (progress coalesced); a
// watcher that falls further behind reads the rest back from the store, so memory stays bounded.
#include "errors.h"
#include "executor.h"
#include "store.h"

#include "angiomesh/util/error.h"

#include "angiomesh/v1/meshing.pb.h"

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <deque>
#include <filesystem>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

namespace angiomesh::server {

struct QueueOptions {
  std::filesystem::path data_dir;      // holds jobs.db and blobs/
  int workers = 2;                     // worker threads, each runs one job at a time
  int max_running = 2;                 // jobs running at once (min with workers)
  int max_queued = 1000;               // QUEUED jobs before submit fails RESOURCE_EXHAUSTED
  double job_timeout_s = 3600;         // wall time per run before the job FAILs (DEADLINE)
  bool fail_interrupted = false;       // on start, RUNNING jobs become FAILED instead of QUEUED
  int64_t max_voxels = int64_t{1} << 30;  // passed to the volume reader
  int subscriber_buffer = 64;          // events buffered per watcher
  double progress_interval_s = 0.25;   // minimum time between stored progress events of a job
  int job_threads = 0;                 // default `threads` parameter of a job; 0 = all cores
};

class Subscription {
 public:
  enum class Kind { kEvent, kPending, kEnd };
  struct Item {
    Kind kind = Kind::kPending;
    v1::JobEvent event;                   // kEvent
    std::exception_ptr error;             // kEnd: null = finished normally
  };
  // Non-blocking: the next event, kEnd after the terminal event (or on error), or kPending; after
  // kPending the notify function is called once (from another thread) when more is available.
  Item next();
  // The watcher is gone: no more notifications.
  void close();

 private:
  friend class JobQueue;
  bool push_live(const v1::JobEvent& event, size_t capacity);  // false: overflowed, unregister
  std::mutex mutex_;
  std::string job_id_;
  std::optional<std::string> tenant_;
  std::deque<v1::JobEvent> buffer_;
  int64_t last_sequence_ = 0;     // newest sequence put into the buffer
  bool needs_catch_up_ = true;    // the store has events the buffer lacks
  bool catching_up_ = false;      // a catch-up task is queued
  bool ended_ = false;            // the terminal event is in the buffer (or an error)
  std::exception_ptr error_;
  bool waiting_ = false;
  bool closed_ = false;
  std::function<void()> notify_;
  std::function<void(std::shared_ptr<Subscription>)> schedule_catch_up_;
  std::weak_ptr<Subscription> self_;
};

class JobQueue {
 public:
  JobQueue(JobStore& store, QueueOptions options);
  ~JobQueue();
  JobQueue(const JobQueue&) = delete;
  JobQueue& operator=(const JobQueue&) = delete;

  void start();
  // Queues a job (state, times and order are set here). Throws InvalidInput (idempotency
  // conflict), ResourceExhausted (queue full), InternalError.
  SubmitResult submit(JobRecord job);
  // Cancels a QUEUED or RUNNING job; returns the job as it is now. Throws Error(kNotFound),
  // PermissionDenied.
  JobRecord cancel(const std::string& job_id, const std::optional<std::string>& tenant);
  // Throws Error(kNotFound), PermissionDenied, Error(kFailedPrecondition) when RUNNING.
  void remove(const std::string& job_id, const std::optional<std::string>& tenant);
  // Throws Error(kNotFound), PermissionDenied.
  JobRecord get(const std::string& job_id, const std::optional<std::string>& tenant);
  std::vector<ArtifactRecord> artifacts(const std::string& job_id);
  int queue_position(const JobRecord& job) { return store_.queue_position(job); }
  int64_t last_sequence(const std::string& job_id) { return store_.last_sequence(job_id); }
  std::vector<JobRecord> list(const JobFilter& filter) { return store_.list(filter); }
  // Starts streaming events after `after`; `notify` as Subscription::next says.
  std::shared_ptr<Subscription> subscribe(const std::string& job_id,
                                          const std::optional<std::string>& tenant,
                                          int64_t after, std::function<void()> notify);
  // Stops claiming, re-queues running jobs (cancelling their stages) and waits for the workers
  // up to `deadline`. Returns true when every worker finished in time.
  bool stop(std::chrono::milliseconds deadline);

  const std::filesystem::path& blob_dir() const { return blob_dir_; }
  std::filesystem::path job_dir(const std::string& job_id) const { return blob_dir_ / job_id; }
  const QueueOptions& options() const { return options_; }

 private:
  struct Running;
  void worker_loop();
  void monitor_loop();
  void run_job(JobRecord job, const std::shared_ptr<Running>& running);
  void catch_up(const std::shared_ptr<Subscription>& sub);
  // Appends an event through `store_call(payload) -> sequence` and publishes it, atomically with
  // respect to catch-ups.
  int64_t emit(const std::string& job_id, v1::JobEvent event,
               const std::function<int64_t(const std::string&)>& store_call);
  void publish_locked(const std::string& job_id, const v1::JobEvent& event);
  void check_access(const JobRecord& job, const std::optional<std::string>& tenant) const;
  void cleanup_orphans();

  JobStore& store_;
  QueueOptions options_;
  std::filesystem::path blob_dir_;
  Executor executor_{2};

  std::mutex events_mutex_;  // held around every event append + publish, and around catch-ups
  std::map<std::string, std::vector<std::shared_ptr<Subscription>>> live_;

  std::mutex mutex_;  // workers, running_, claims
  std::condition_variable cv_;
  bool stopping_ = false;
  int running_count_ = 0;
  std::map<std::string, std::shared_ptr<Running>> running_;
  std::vector<std::thread> workers_;
  std::thread monitor_;
};

int64_t now_unix_ms();

}  // namespace angiomesh::server
