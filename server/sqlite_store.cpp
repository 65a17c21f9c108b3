// JobStore on SQLite: one connection in WAL mode with synchronous=FULL, serialised by a mutex.
#include "store.h"

#include "angiomesh/util/error.h"

#include <nlohmann/json.hpp>
#include <sqlite3.h>

#include <mutex>

namespace angiomesh::server {

bool is_terminal(JobState state) {
  return state == JobState::kSucceeded || state == JobState::kFailed ||
         state == JobState::kCancelled;
}

namespace {

constexpr const char* kSchema = R"sql(
CREATE TABLE IF NOT EXISTS jobs (
  seq INTEGER PRIMARY KEY AUTOINCREMENT,
  id TEXT NOT NULL UNIQUE,
  tenant TEXT NOT NULL,
  state INTEGER NOT NULL,
  priority INTEGER NOT NULL,
  created_ms INTEGER NOT NULL,
  started_ms INTEGER NOT NULL DEFAULT 0,
  finished_ms INTEGER NOT NULL DEFAULT 0,
  spec BLOB NOT NULL,
  labels TEXT NOT NULL,
  idem_key TEXT NOT NULL,
  fingerprint TEXT NOT NULL,
  input_file TEXT NOT NULL,
  input_bytes INTEGER NOT NULL,
  input_sha256 TEXT NOT NULL,
  current_stage TEXT NOT NULL DEFAULT '',
  progress REAL NOT NULL DEFAULT 0,
  stages_json TEXT NOT NULL DEFAULT '[]',
  error_code TEXT NOT NULL DEFAULT '',
  error_message TEXT NOT NULL DEFAULT '',
  error_stage TEXT NOT NULL DEFAULT '',
  attempts INTEGER NOT NULL DEFAULT 0
);
CREATE UNIQUE INDEX IF NOT EXISTS jobs_idem ON jobs(tenant, idem_key) WHERE idem_key <> '';
CREATE INDEX IF NOT EXISTS jobs_queue ON jobs(state, priority DESC, seq);
CREATE TABLE IF NOT EXISTS job_labels (
  job_id TEXT NOT NULL, key TEXT NOT NULL, value TEXT NOT NULL, PRIMARY KEY(job_id, key));
CREATE INDEX IF NOT EXISTS job_labels_kv ON job_labels(key, value);
CREATE TABLE IF NOT EXISTS events (
  seq INTEGER PRIMARY KEY AUTOINCREMENT, job_id TEXT NOT NULL, payload BLOB NOT NULL);
CREATE INDEX IF NOT EXISTS events_job ON events(job_id, seq);
CREATE TABLE IF NOT EXISTS artifacts (
  job_id TEXT NOT NULL, stage TEXT NOT NULL, number INTEGER NOT NULL, kind INTEGER NOT NULL,
  file TEXT NOT NULL, bytes INTEGER NOT NULL, sha256 TEXT NOT NULL, PRIMARY KEY(job_id, stage));
)sql";

constexpr const char* kJobColumns =
    "seq, id, tenant, state, priority, created_ms, started_ms, finished_ms, spec, labels, "
    "idem_key, fingerprint, input_file, input_bytes, input_sha256, current_stage, progress, "
    "stages_json, error_code, error_message, error_stage, attempts";

class Statement {
 public:
  Statement(sqlite3* db, const std::string& sql) : db_(db) {
    if (sqlite3_prepare_v2(db, sql.c_str(), -1, &stmt_, nullptr) != SQLITE_OK)
      throw InternalError("store", std::string("SQL prepare failed: ") + sqlite3_errmsg(db));
  }
  ~Statement() { sqlite3_finalize(stmt_); }
  Statement(const Statement&) = delete;
  Statement& operator=(const Statement&) = delete;

  Statement& bind(int i, int64_t v) { return check(sqlite3_bind_int64(stmt_, i, v)); }
  Statement& bind(int i, int v) { return bind(i, static_cast<int64_t>(v)); }
  Statement& bind(int i, double v) { return check(sqlite3_bind_double(stmt_, i, v)); }
  Statement& bind(int i, const std::string& v) {
    return check(sqlite3_bind_text(stmt_, i, v.data(), static_cast<int>(v.size()),
                                   SQLITE_TRANSIENT));
  }
  Statement& bind_blob(int i, const std::string& v) {
    return check(sqlite3_bind_blob(stmt_, i, v.data(), static_cast<int>(v.size()),
                                   SQLITE_TRANSIENT));
  }
  // True while a row is available.
  bool step() {
    const int rc = sqlite3_step(stmt_);
    if (rc == SQLITE_ROW) return true;
    if (rc == SQLITE_DONE) return false;
    if (rc == SQLITE_CONSTRAINT)
      throw InvalidInput("store", std::string("constraint violated: ") + sqlite3_errmsg(db_));
    throw InternalError("store", std::string("SQL step failed: ") + sqlite3_errmsg(db_));
  }
  int64_t i64(int c) const { return sqlite3_column_int64(stmt_, c); }
  double f64(int c) const { return sqlite3_column_double(stmt_, c); }
  std::string text(int c) const {
    const auto* p = static_cast<const char*>(sqlite3_column_blob(stmt_, c));
    return p ? std::string(p, static_cast<size_t>(sqlite3_column_bytes(stmt_, c))) : std::string();
  }

 private:
  Statement& check(int rc) {
    if (rc != SQLITE_OK)
      throw InternalError("store", std::string("SQL bind failed: ") + sqlite3_errmsg(db_));
    return *this;
  }
  sqlite3* db_;
  sqlite3_stmt* stmt_ = nullptr;
};

JobRecord read_job(const Statement& s) {
  JobRecord j;
  j.order = s.i64(0);
  j.id = s.text(1);
  j.tenant = s.text(2);
  j.state = static_cast<JobState>(s.i64(3));
  j.priority = static_cast<int>(s.i64(4));
  j.created_ms = s.i64(5);
  j.started_ms = s.i64(6);
  j.finished_ms = s.i64(7);
  j.spec = s.text(8);
  const nlohmann::json labels = nlohmann::json::parse(s.text(9), nullptr, false);
  if (labels.is_object())
    for (auto it = labels.begin(); it != labels.end(); ++it)
      if (it.value().is_string()) j.labels[it.key()] = it.value().get<std::string>();
  j.idempotency_key = s.text(10);
  j.fingerprint = s.text(11);
  j.input_file = s.text(12);
  j.input_bytes = s.i64(13);
  j.input_sha256 = s.text(14);
  j.current_stage = s.text(15);
  j.progress = s.f64(16);
  j.stages_json = s.text(17);
  j.error_code = s.text(18);
  j.error_message = s.text(19);
  j.error_stage = s.text(20);
  j.attempts = static_cast<int>(s.i64(21));
  return j;
}

class SqliteStore final : public JobStore {
 public:
  explicit SqliteStore(const std::filesystem::path& path) {
    if (sqlite3_open_v2(path.c_str(), &db_,
                        SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_NOMUTEX,
                        nullptr) != SQLITE_OK) {
      const std::string message = db_ ? sqlite3_errmsg(db_) : "out of memory";
      sqlite3_close(db_);
      throw InternalError("store", "cannot open " + path.string() + ": " + message);
    }
    sqlite3_busy_timeout(db_, 5000);
    exec("PRAGMA journal_mode=WAL");
    exec("PRAGMA synchronous=FULL");
    exec("PRAGMA foreign_keys=ON");
    exec(kSchema);
  }
  ~SqliteStore() override { sqlite3_close(db_); }

  SubmitResult submit(JobRecord job, const std::string& first_event, int max_queued) override {
    std::lock_guard lock(mutex_);
    Transaction tx(*this);
    if (!job.idempotency_key.empty()) {
      Statement s(db_, std::string("SELECT ") + kJobColumns +
                           " FROM jobs WHERE tenant = ? AND idem_key = ?");
      s.bind(1, job.tenant).bind(2, job.idempotency_key);
      if (s.step()) {
        JobRecord existing = read_job(s);
        if (existing.fingerprint != job.fingerprint)
          throw InvalidInput("submit", "idempotency key '" + job.idempotency_key +
                                           "' was used for job " + existing.id +
                                           " with a different spec or upload");
        tx.commit();
        return {existing, true};
      }
    }
    if (count_locked(JobState::kQueued) >= max_queued)
      throw ResourceExhausted("submit", "the queue is full (" + std::to_string(max_queued) +
                                            " jobs queued); retry later");
    Statement s(db_,
                "INSERT INTO jobs (id, tenant, state, priority, created_ms, spec, labels, "
                "idem_key, fingerprint, input_file, input_bytes, input_sha256) "
                "VALUES (?,?,?,?,?,?,?,?,?,?,?,?)");
    nlohmann::json labels = nlohmann::json::object();
    for (const auto& [k, v] : job.labels) labels[k] = v;
    s.bind(1, job.id).bind(2, job.tenant).bind(3, static_cast<int>(job.state)).bind(4, job.priority);
    s.bind(5, job.created_ms).bind_blob(6, job.spec).bind(7, labels.dump());
    s.bind(8, job.idempotency_key).bind(9, job.fingerprint).bind(10, job.input_file);
    s.bind(11, job.input_bytes).bind(12, job.input_sha256);
    s.step();
    job.order = sqlite3_last_insert_rowid(db_);
    for (const auto& [k, v] : job.labels) {
      Statement l(db_, "INSERT INTO job_labels (job_id, key, value) VALUES (?,?,?)");
      l.bind(1, job.id).bind(2, k).bind(3, v);
      l.step();
    }
    append_locked(job.id, first_event);
    tx.commit();
    return {job, false};
  }

  std::optional<std::pair<JobRecord, int64_t>> claim(
      int64_t now_ms, const std::function<std::string(const JobRecord&)>& make_event) override {
    std::lock_guard lock(mutex_);
    Transaction tx(*this);
    Statement s(db_, std::string("SELECT ") + kJobColumns +
                         " FROM jobs WHERE state = 1 ORDER BY priority DESC, seq LIMIT 1");
    if (!s.step()) return std::nullopt;
    JobRecord job = read_job(s);
    job.state = JobState::kRunning;
    job.started_ms = now_ms;
    job.attempts += 1;
    job.progress = 0;
    update_locked(job);
    const int64_t seq = append_locked(job.id, make_event(job));
    tx.commit();
    return std::make_pair(std::move(job), seq);
  }

  int64_t update(const JobRecord& job, const std::optional<std::string>& event) override {
    std::lock_guard lock(mutex_);
    Transaction tx(*this);
    update_locked(job);
    const int64_t seq = event ? append_locked(job.id, *event) : 0;
    tx.commit();
    return seq;
  }

  int64_t append_event(const std::string& job_id, const std::string& payload) override {
    std::lock_guard lock(mutex_);
    return append_locked(job_id, payload);
  }

  std::vector<EventRecord> events_since(const std::string& job_id, int64_t after,
                                        int limit) override {
    std::lock_guard lock(mutex_);
    Statement s(db_, "SELECT seq, payload FROM events WHERE job_id = ? AND seq > ? ORDER BY seq "
                     "LIMIT ?");
    s.bind(1, job_id).bind(2, after).bind(3, limit);
    std::vector<EventRecord> out;
    while (s.step()) out.push_back({s.i64(0), s.text(1)});
    return out;
  }

  int64_t last_sequence(const std::string& job_id) override {
    std::lock_guard lock(mutex_);
    Statement s(db_, "SELECT COALESCE(MAX(seq), 0) FROM events WHERE job_id = ?");
    s.bind(1, job_id);
    s.step();
    return s.i64(0);
  }

  std::optional<JobRecord> get(const std::string& job_id) override {
    std::lock_guard lock(mutex_);
    Statement s(db_, std::string("SELECT ") + kJobColumns + " FROM jobs WHERE id = ?");
    s.bind(1, job_id);
    if (!s.step()) return std::nullopt;
    return read_job(s);
  }

  std::vector<JobRecord> list(const JobFilter& filter) override {
    std::lock_guard lock(mutex_);
    std::string sql = std::string("SELECT ") + kJobColumns + " FROM jobs WHERE 1=1";
    if (filter.tenant) sql += " AND tenant = ?";
    if (filter.before_order > 0) sql += " AND seq < ?";
    if (!filter.states.empty()) {
      sql += " AND state IN (";
      for (size_t i = 0; i < filter.states.size(); ++i) sql += i ? ",?" : "?";
      sql += ")";
    }
    for (size_t i = 0; i < filter.labels.size(); ++i)
      sql += " AND EXISTS (SELECT 1 FROM job_labels l WHERE l.job_id = jobs.id AND l.key = ? AND "
             "l.value = ?)";
    sql += " ORDER BY seq DESC LIMIT ?";
    Statement s(db_, sql);
    int i = 1;
    if (filter.tenant) s.bind(i++, *filter.tenant);
    if (filter.before_order > 0) s.bind(i++, filter.before_order);
    for (JobState st : filter.states) s.bind(i++, static_cast<int>(st));
    for (const auto& [k, v] : filter.labels) {
      s.bind(i++, k);
      s.bind(i++, v);
    }
    s.bind(i, filter.limit);
    std::vector<JobRecord> out;
    while (s.step()) out.push_back(read_job(s));
    return out;
  }

  int queue_position(const JobRecord& job) override {
    std::lock_guard lock(mutex_);
    Statement s(db_, "SELECT state, priority, seq FROM jobs WHERE id = ?");
    s.bind(1, job.id);
    if (!s.step() || s.i64(0) != static_cast<int>(JobState::kQueued)) return -1;
    const int64_t priority = s.i64(1), seq = s.i64(2);
    Statement c(db_, "SELECT COUNT(*) FROM jobs WHERE state = 1 AND (priority > ? OR "
                     "(priority = ? AND seq < ?))");
    c.bind(1, priority).bind(2, priority).bind(3, seq);
    c.step();
    return static_cast<int>(c.i64(0));
  }

  int count(JobState state) override {
    std::lock_guard lock(mutex_);
    return count_locked(state);
  }

  bool remove(const std::string& job_id) override {
    std::lock_guard lock(mutex_);
    Transaction tx(*this);
    Statement s(db_, "SELECT state FROM jobs WHERE id = ?");
    s.bind(1, job_id);
    if (!s.step()) return false;
    if (s.i64(0) == static_cast<int>(JobState::kRunning))
      throw Error(ErrorCode::kFailedPrecondition, "delete",
                  "job " + job_id + " is RUNNING; cancel it first");
    for (const char* table : {"events", "artifacts", "job_labels"}) {
      Statement d(db_, std::string("DELETE FROM ") + table + " WHERE job_id = ?");
      d.bind(1, job_id);
      d.step();
    }
    Statement d(db_, "DELETE FROM jobs WHERE id = ?");
    d.bind(1, job_id);
    d.step();
    tx.commit();
    return true;
  }

  void add_artifact(const ArtifactRecord& a, const std::string& event) override {
    std::lock_guard lock(mutex_);
    Transaction tx(*this);
    Statement s(db_, "INSERT OR REPLACE INTO artifacts (job_id, stage, number, kind, file, bytes, "
                     "sha256) VALUES (?,?,?,?,?,?,?)");
    s.bind(1, a.job_id).bind(2, a.stage).bind(3, a.number).bind(4, a.kind).bind(5, a.file);
    s.bind(6, a.bytes).bind(7, a.sha256);
    s.step();
    append_locked(a.job_id, event);
    tx.commit();
  }

  std::vector<ArtifactRecord> artifacts(const std::string& job_id) override {
    std::lock_guard lock(mutex_);
    Statement s(db_, "SELECT job_id, stage, number, kind, file, bytes, sha256 FROM artifacts "
                     "WHERE job_id = ? ORDER BY number");
    s.bind(1, job_id);
    std::vector<ArtifactRecord> out;
    while (s.step())
      out.push_back({s.text(0), s.text(1), static_cast<int>(s.i64(2)), static_cast<int>(s.i64(3)),
                     s.text(4), s.i64(5), s.text(6)});
    return out;
  }

  std::vector<std::string> all_job_ids() override {
    std::lock_guard lock(mutex_);
    Statement s(db_, "SELECT id FROM jobs");
    std::vector<std::string> out;
    while (s.step()) out.push_back(s.text(0));
    return out;
  }

  int recover(bool fail_interrupted, int64_t now_ms,
              const std::function<std::string(const JobRecord&)>& make_event) override {
    std::lock_guard lock(mutex_);
    Transaction tx(*this);
    std::vector<JobRecord> running;
    {
      Statement s(db_, std::string("SELECT ") + kJobColumns + " FROM jobs WHERE state = 2");
      while (s.step()) running.push_back(read_job(s));
    }
    for (JobRecord& job : running) {
      if (fail_interrupted) {
        job.state = JobState::kFailed;
        job.finished_ms = now_ms;
        job.error_code = "INTERRUPTED";
        job.error_message = "the server stopped while the job ran (--fail-interrupted)";
      } else {
        job.state = JobState::kQueued;
        job.progress = 0;
      }
      update_locked(job);
      append_locked(job.id, make_event(job));
    }
    tx.commit();
    return static_cast<int>(running.size());
  }

 private:
  class Transaction {
   public:
    explicit Transaction(SqliteStore& store) : store_(store) { store_.exec("BEGIN IMMEDIATE"); }
    ~Transaction() {
      if (!done_) sqlite3_exec(store_.db_, "ROLLBACK", nullptr, nullptr, nullptr);
    }
    void commit() {
      store_.exec("COMMIT");
      done_ = true;
    }

   private:
    SqliteStore& store_;
    bool done_ = false;
  };

  void exec(const char* sql) {
    char* error = nullptr;
    if (sqlite3_exec(db_, sql, nullptr, nullptr, &error) != SQLITE_OK) {
      std::string message = error ? error : "unknown";
      sqlite3_free(error);
      throw InternalError("store", "SQL failed (" + std::string(sql).substr(0, 40) + "): " + message);
    }
  }

  int count_locked(JobState state) {
    Statement s(db_, "SELECT COUNT(*) FROM jobs WHERE state = ?");
    s.bind(1, static_cast<int>(state));
    s.step();
    return static_cast<int>(s.i64(0));
  }

  int64_t append_locked(const std::string& job_id, const std::string& payload) {
    Statement s(db_, "INSERT INTO events (job_id, payload) VALUES (?, ?)");
    s.bind(1, job_id).bind_blob(2, payload);
    s.step();
    return sqlite3_last_insert_rowid(db_);
  }

  void update_locked(const JobRecord& j) {
    Statement s(db_,
                "UPDATE jobs SET state=?, started_ms=?, finished_ms=?, current_stage=?, "
                "progress=?, stages_json=?, error_code=?, error_message=?, error_stage=?, "
                "attempts=? WHERE id=?");
    s.bind(1, static_cast<int>(j.state)).bind(2, j.started_ms).bind(3, j.finished_ms);
    s.bind(4, j.current_stage).bind(5, j.progress).bind(6, j.stages_json).bind(7, j.error_code);
    s.bind(8, j.error_message).bind(9, j.error_stage).bind(10, j.attempts).bind(11, j.id);
    s.step();
  }

  std::mutex mutex_;
  sqlite3* db_ = nullptr;
};

}  // namespace

std::unique_ptr<JobStore> open_sqlite_store(const std::filesystem::path& path) {
  return std::make_unique<SqliteStore>(path);
}

}  // namespace angiomesh::server
