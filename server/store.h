#pragma once
// The durable job store (DESIGN §2 Jobs): jobs, their events and artifacts. One implementation
// today (SQLite in WAL mode under --data-dir); a PostgreSQL one comes with scale-out.
//
// Contract: every mutating call is one transaction, committed (durable) when it returns. All
// methods are thread-safe. Errors: InternalError on database failure; the specific errors are
// documented per method. Event payloads are opaque bytes (serialized angiomesh.v1.JobEvent
// without its sequence number, which is the returned/stored sequence).
#include <cstdint>
#include <filesystem>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace angiomesh::server {

// Numeric values equal angiomesh.v1.JobState.
enum class JobState { kQueued = 1, kRunning = 2, kSucceeded = 3, kFailed = 4, kCancelled = 5 };
bool is_terminal(JobState state);

struct JobRecord {
  std::string id;
  std::string tenant;                       // "" when the server has no tokens
  JobState state = JobState::kQueued;
  int priority = 0;                         // 0..9, higher first
  int64_t order = 0;                        // submission order (FIFO within a priority); by store
  int64_t created_ms = 0, started_ms = 0, finished_ms = 0;  // Unix ms; 0 = not yet
  std::string spec;                         // serialized angiomesh.v1.JobSpec
  std::map<std::string, std::string> labels;
  std::string idempotency_key;              // "" = none
  std::string fingerprint;                  // SHA-256 over spec and upload, for idempotency
  std::string input_file;                   // upload blob, relative to the blob folder
  int64_t input_bytes = 0;
  std::string input_sha256;
  std::string current_stage;
  double progress = 0;                      // 0..1 within current_stage
  std::string stages_json = "[]";           // finished stages: [{"name","seconds",…}]
  std::string error_code, error_message, error_stage;
  int attempts = 0;                         // times a worker claimed it
};

struct ArtifactRecord {
  std::string job_id;
  std::string stage;
  int number = 0;         // 1-based stage number
  int kind = 0;           // angiomesh.v1.ArtifactKind
  std::string file;       // blob path relative to the blob folder
  int64_t bytes = 0;
  std::string sha256;
};

struct EventRecord {
  int64_t sequence = 0;
  std::string payload;
};

struct JobFilter {
  std::optional<std::string> tenant;           // nullopt = every tenant
  std::vector<JobState> states;                // empty = any
  std::map<std::string, std::string> labels;   // all must match
  int limit = 100;
  int64_t before_order = 0;                    // paging: only jobs with order < this; 0 = none
};

struct SubmitResult {
  JobRecord job;
  bool existing = false;  // the idempotency key named an existing job with the same fingerprint
};

class JobStore {
 public:
  virtual ~JobStore() = default;

  // Inserts a QUEUED job and its first event. If (tenant, idempotency_key) exists: same
  // fingerprint → returns that job with existing=true; otherwise throws InvalidInput. Throws
  // ResourceExhausted when `max_queued` jobs are already QUEUED.
  virtual SubmitResult submit(JobRecord job, const std::string& first_event, int max_queued) = 0;
  // Takes the QUEUED job with the highest priority (oldest first), marks it RUNNING with
  // started_ms=now_ms and attempts+1, appends make_event(updated job). nullopt when none is
  // queued. Returns the job and the event's sequence.
  virtual std::optional<std::pair<JobRecord, int64_t>> claim(
      int64_t now_ms, const std::function<std::string(const JobRecord&)>& make_event) = 0;
  // Writes every mutable field of `job` (state, times, progress, stages, errors) and, when
  // `event` is given, appends it in the same transaction; returns its sequence (0 without one).
  virtual int64_t update(const JobRecord& job, const std::optional<std::string>& event) = 0;
  virtual int64_t append_event(const std::string& job_id, const std::string& payload) = 0;
  // Events with sequence > after, oldest first, at most `limit`.
  virtual std::vector<EventRecord> events_since(const std::string& job_id, int64_t after,
                                                int limit) = 0;
  virtual int64_t last_sequence(const std::string& job_id) = 0;
  virtual std::optional<JobRecord> get(const std::string& job_id) = 0;
  virtual std::vector<JobRecord> list(const JobFilter& filter) = 0;
  // 0-based position among QUEUED jobs, -1 when the job is not QUEUED.
  virtual int queue_position(const JobRecord& job) = 0;
  virtual int count(JobState state) = 0;
  // Removes the job with its events and artifacts rows (the caller removes the blobs).
  // Throws Error(kFailedPrecondition) when it is RUNNING; returns false when it does not exist.
  virtual bool remove(const std::string& job_id) = 0;
  virtual void add_artifact(const ArtifactRecord& artifact, const std::string& event) = 0;
  virtual std::vector<ArtifactRecord> artifacts(const std::string& job_id) = 0;
  virtual std::vector<std::string> all_job_ids() = 0;
  // Startup recovery: every RUNNING job becomes QUEUED (or FAILED when fail_interrupted), with
  // the event made by `make_event(job, new_state)`. Returns the jobs changed.
  virtual int recover(bool fail_interrupted, int64_t now_ms,
                      const std::function<std::string(const JobRecord&)>& make_event) = 0;
};

// Opens (creating when needed) the SQLite store at `path` in WAL mode, synchronous=FULL.
std::unique_ptr<JobStore> open_sqlite_store(const std::filesystem::path& path);

}  // namespace angiomesh::server
