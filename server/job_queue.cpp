#include "job_queue.h"

#include "durable.h"
#include "zip.h"

#include "angiomesh/mesh/io.h"
#include "angiomesh/pipeline/pipeline.h"
#include "angiomesh/volume/io.h"

#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include <fstream>
#include <set>

namespace angiomesh::server {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

int64_t now_unix_ms() {
  return std::chrono::duration_cast<std::chrono::milliseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

namespace {

enum class StopReason { kNone, kUser, kTimeout, kShutdown };

std::string serialize(v1::JobEvent event) {
  event.clear_sequence();
  return event.SerializeAsString();
}

v1::JobEvent finished_event(const JobRecord& job) {
  v1::JobEvent e;
  auto* f = e.mutable_finished();
  f->set_state(static_cast<v1::JobState>(job.state));
  f->set_error_code(job.error_code);
  f->set_error_message(job.error_message);
  f->set_error_stage(job.error_stage);
  return e;
}

pipeline::Seed to_seed(const v1::Seed& s) {
  pipeline::Seed seed;
  seed.kind = s.frame() == v1::Seed::PHYSICAL_MM ? pipeline::Seed::Kind::kPhysical
                                                 : pipeline::Seed::Kind::kVoxel;
  seed.value = {s.x(), s.y(), s.z()};
  return seed;
}

volume::RawHeader raw_header(const v1::RawVolumeHeader& h) {
  volume::RawHeader r;
  for (int i = 0; i < 3 && i < h.dims_size(); ++i) r.dims[i] = h.dims(i);
  if (h.spacing_size() == 3) r.spacing = {h.spacing(0), h.spacing(1), h.spacing(2)};
  if (h.origin_size() == 3) r.origin = {h.origin(0), h.origin(1), h.origin(2)};
  if (h.direction_size() == 9)
    for (int i = 0; i < 9; ++i) r.direction(i / 3, i % 3) = h.direction(i);
  using T = volume::ScalarType;
  static const std::map<v1::ScalarType, T> kTypes = {
      {v1::UINT8, T::kUint8},   {v1::INT8, T::kInt8},       {v1::UINT16, T::kUint16},
      {v1::INT16, T::kInt16},   {v1::UINT32, T::kUint32},   {v1::INT32, T::kInt32},
      {v1::FLOAT32, T::kFloat32}, {v1::FLOAT64, T::kFloat64}};
  const auto it = kTypes.find(h.type());
  if (it == kTypes.end()) throw InvalidInput("volume", "raw header: scalar type is required");
  r.type = it->second;
  r.byte_order = h.byte_order() == v1::BYTE_ORDER_BIG_ENDIAN ? volume::ByteOrder::kBig
                                                             : volume::ByteOrder::kLittle;
  return r;
}

std::string read_all(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InternalError("volume", "upload " + path.filename().string() + " is missing");
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

}  // namespace

// ---------------------------------------------------------------------------- Subscription

Subscription::Item Subscription::next() {
  std::unique_lock lock(mutex_);
  Item item;
  if (!buffer_.empty()) {
    item.kind = Kind::kEvent;
    item.event = std::move(buffer_.front());
    buffer_.pop_front();
    return item;
  }
  if (ended_) {
    item.kind = Kind::kEnd;
    item.error = error_;
    return item;
  }
  waiting_ = true;
  if (needs_catch_up_ && !catching_up_) {
    catching_up_ = true;
    auto schedule = schedule_catch_up_;
    auto self = self_.lock();
    lock.unlock();
    schedule(self);
  }
  return item;
}

void Subscription::close() {
  std::lock_guard lock(mutex_);
  closed_ = true;
  notify_ = nullptr;
}

bool Subscription::push_live(const v1::JobEvent& event, size_t capacity) {
  std::function<void()> notify;
  bool keep = true;
  {
    std::lock_guard lock(mutex_);
    if (closed_) return false;
    if (event.sequence() <= last_sequence_) return true;
    if (event.has_progress() && !buffer_.empty() && buffer_.back().has_progress() &&
        buffer_.back().progress().stage() == event.progress().stage()) {
      buffer_.back() = event;  // coalesce: only the newest progress of a stage matters
      last_sequence_ = event.sequence();
    } else if (buffer_.size() >= capacity) {
      needs_catch_up_ = true;  // the rest is read back from the store when the buffer drains
      keep = false;
    } else {
      buffer_.push_back(event);
      last_sequence_ = event.sequence();
      if (event.has_finished()) ended_ = true;
    }
    if (waiting_ && (!buffer_.empty() || ended_)) {
      waiting_ = false;
      notify = notify_;
    }
  }
  if (notify) notify();
  return keep && !event.has_finished();
}

// ---------------------------------------------------------------------------- JobQueue

struct JobQueue::Running {
  CancelToken token;
  std::atomic<StopReason> reason{StopReason::kNone};
  Clock::time_point deadline;
};

JobQueue::JobQueue(JobStore& store, QueueOptions options)
    : store_(store), options_(std::move(options)), blob_dir_(options_.data_dir / "blobs") {
  fs::create_directories(blob_dir_);
}

JobQueue::~JobQueue() { stop(std::chrono::milliseconds(0)); }

void JobQueue::start() {
  const int removed = remove_partials(blob_dir_);
  cleanup_orphans();
  const int recovered = store_.recover(
      options_.fail_interrupted, now_unix_ms(), [](const JobRecord& job) {
        v1::JobEvent e;
        if (job.state == JobState::kQueued) {
          e.mutable_requeued()->set_reason("the server restarted while the job ran");
        } else {
          e = finished_event(job);
        }
        e.set_job_id(job.id);
        e.set_unix_ms(now_unix_ms());
        return serialize(e);
      });
  spdlog::info("store recovered: {} interrupted jobs {}, {} partial files removed", recovered,
               options_.fail_interrupted ? "failed" : "re-queued", removed);
  const int workers = std::max(1, std::min(options_.workers, std::max(1, options_.max_running)));
  for (int i = 0; i < workers; ++i) workers_.emplace_back([this] { worker_loop(); });
  monitor_ = std::thread([this] { monitor_loop(); });
}

void JobQueue::cleanup_orphans() {
  const auto ids = store_.all_job_ids();
  const std::set<std::string> known(ids.begin(), ids.end());
  std::error_code ec;
  for (const auto& entry : fs::directory_iterator(blob_dir_, ec)) {
    const std::string name = entry.path().filename().string();
    if (!known.count(name)) {
      spdlog::info("removing blob folder {} of an unacknowledged upload", name);
      fs::remove_all(entry.path(), ec);
    }
  }
}

int64_t JobQueue::emit(const std::string& job_id, v1::JobEvent event,
                       const std::function<int64_t(const std::string&)>& store_call) {
  std::lock_guard lock(events_mutex_);
  event.set_job_id(job_id);
  event.set_unix_ms(now_unix_ms());
  const int64_t seq = store_call(serialize(event));
  event.set_sequence(seq);
  publish_locked(job_id, event);
  return seq;
}

void JobQueue::publish_locked(const std::string& job_id, const v1::JobEvent& event) {
  const auto it = live_.find(job_id);
  if (it == live_.end()) return;
  auto& subs = it->second;
  std::erase_if(subs, [&](const std::shared_ptr<Subscription>& s) {
    return !s->push_live(event, static_cast<size_t>(options_.subscriber_buffer));
  });
  if (subs.empty()) live_.erase(it);
}

SubmitResult JobQueue::submit(JobRecord job) {
  job.state = JobState::kQueued;
  job.created_ms = now_unix_ms();
  SubmitResult result;
  try {
    v1::JobEvent queued;
    std::lock_guard lock(events_mutex_);  // no watcher can exist yet; keeps sequence order
    queued.set_job_id(job.id);
    queued.set_unix_ms(job.created_ms);
    queued.mutable_queued()->set_position(store_.count(JobState::kQueued));
    result = store_.submit(job, serialize(queued), options_.max_queued);
  } catch (...) {
    std::error_code ec;
    fs::remove_all(job_dir(job.id), ec);
    throw;
  }
  if (result.existing) {
    std::error_code ec;
    fs::remove_all(job_dir(job.id), ec);
  } else {
    spdlog::info("job {} queued (priority {}, {} bytes)", job.id, job.priority, job.input_bytes);
    cv_.notify_all();
  }
  return result;
}

void JobQueue::check_access(const JobRecord& job, const std::optional<std::string>& tenant) const {
  if (tenant && job.tenant != *tenant)
    throw PermissionDenied("job " + job.id + " belongs to another tenant");
}

JobRecord JobQueue::get(const std::string& job_id, const std::optional<std::string>& tenant) {
  auto job = store_.get(job_id);
  if (!job) throw Error(ErrorCode::kNotFound, "job", "no job " + job_id);
  check_access(*job, tenant);
  return *job;
}

std::vector<ArtifactRecord> JobQueue::artifacts(const std::string& job_id) {
  return store_.artifacts(job_id);
}

JobRecord JobQueue::cancel(const std::string& job_id, const std::optional<std::string>& tenant) {
  std::unique_lock lock(mutex_);  // no claim can take the job meanwhile
  JobRecord job = get(job_id, tenant);
  if (job.state == JobState::kRunning) {
    const auto it = running_.find(job_id);
    if (it != running_.end()) {
      StopReason expected = StopReason::kNone;
      it->second->reason.compare_exchange_strong(expected, StopReason::kUser);
      it->second->token.cancel();
      spdlog::info("job {} cancel requested", job_id);
    }
  } else if (job.state == JobState::kQueued) {
    job.state = JobState::kCancelled;
    job.finished_ms = now_unix_ms();
    job.error_code = "CANCELLED";
    job.error_message = "cancelled while queued";
    emit(job.id, finished_event(job),
         [&](const std::string& payload) { return store_.update(job, payload); });
    spdlog::info("job {} cancelled while queued", job_id);
  }
  return job;
}

void JobQueue::remove(const std::string& job_id, const std::optional<std::string>& tenant) {
  std::unique_lock lock(mutex_);
  const JobRecord job = get(job_id, tenant);
  if (!store_.remove(job_id)) throw Error(ErrorCode::kNotFound, "job", "no job " + job_id);
  std::error_code ec;
  fs::remove_all(job_dir(job_id), ec);
  spdlog::info("job {} deleted with its upload and artifacts", job_id);
}

std::shared_ptr<Subscription> JobQueue::subscribe(const std::string& job_id,
                                                  const std::optional<std::string>& tenant,
                                                  int64_t after, std::function<void()> notify) {
  auto sub = std::make_shared<Subscription>();
  sub->job_id_ = job_id;
  sub->tenant_ = tenant;
  sub->last_sequence_ = std::max<int64_t>(0, after);
  sub->notify_ = std::move(notify);
  sub->self_ = sub;
  sub->schedule_catch_up_ = [this](std::shared_ptr<Subscription> s) {
    executor_.post([this, s] { catch_up(s); });
  };
  return sub;
}

void JobQueue::catch_up(const std::shared_ptr<Subscription>& sub) {
  constexpr int kBatch = 256;
  std::function<void()> notify;
  {
    std::lock_guard events_lock(events_mutex_);
    std::lock_guard lock(sub->mutex_);
    sub->catching_up_ = false;
    if (sub->closed_) return;
    try {
      const JobRecord job = get(sub->job_id_, sub->tenant_);
      const auto events = store_.events_since(job.id, sub->last_sequence_, kBatch);
      for (const auto& record : events) {
        v1::JobEvent e;
        e.ParseFromString(record.payload);
        e.set_sequence(record.sequence);
        sub->last_sequence_ = record.sequence;
        const bool terminal = e.has_finished();
        sub->buffer_.push_back(std::move(e));
        if (terminal) {
          sub->ended_ = true;
          break;
        }
      }
      if (!sub->ended_ && static_cast<int>(events.size()) < kBatch) {
        sub->needs_catch_up_ = false;
        if (is_terminal(job.state)) {
          sub->ended_ = true;  // resumed after the terminal event
        } else {
          if (job.state == JobState::kQueued) {
            v1::JobEvent q;
            q.set_job_id(job.id);
            q.set_sequence(sub->last_sequence_);
            q.set_unix_ms(now_unix_ms());
            q.mutable_queued()->set_position(store_.queue_position(job));
            sub->buffer_.push_back(std::move(q));
          }
          live_[job.id].push_back(sub);
        }
      }
    } catch (...) {
      sub->error_ = std::current_exception();
      sub->ended_ = true;
    }
    if (sub->waiting_ && (!sub->buffer_.empty() || sub->ended_)) {
      sub->waiting_ = false;
      notify = sub->notify_;
    }
  }
  if (notify) notify();
}

void JobQueue::worker_loop() {
  for (;;) {
    std::shared_ptr<Running> running;
    std::optional<JobRecord> job;
    {
      std::unique_lock lock(mutex_);
      if (stopping_) return;
      std::optional<std::pair<JobRecord, int64_t>> claimed;
      try {
        std::lock_guard events_lock(events_mutex_);
        claimed = store_.claim(now_unix_ms(), [](const JobRecord& j) {
          v1::JobEvent e;
          e.set_job_id(j.id);
          e.set_unix_ms(now_unix_ms());
          e.mutable_started()->set_attempt(j.attempts);
          return serialize(e);
        });
        if (claimed) {
          v1::JobEvent e;
          e.set_job_id(claimed->first.id);
          e.set_sequence(claimed->second);
          e.set_unix_ms(now_unix_ms());
          e.mutable_started()->set_attempt(claimed->first.attempts);
          publish_locked(claimed->first.id, e);
        }
      } catch (const std::exception& e) {
        spdlog::error("claiming a job failed: {}", e.what());
      }
      if (!claimed) {
        cv_.wait_for(lock, std::chrono::seconds(1));
        continue;
      }
      job = std::move(claimed->first);
      running = std::make_shared<Running>();
      running->deadline =
          Clock::now() + std::chrono::milliseconds(static_cast<int64_t>(options_.job_timeout_s * 1000));
      running_[job->id] = running;
      ++running_count_;
    }
    run_job(std::move(*job), running);
    {
      std::lock_guard lock(mutex_);
      running_.erase(job->id);
      --running_count_;
    }
    cv_.notify_all();
  }
}

void JobQueue::monitor_loop() {
  std::unique_lock lock(mutex_);
  while (!stopping_) {
    cv_.wait_for(lock, std::chrono::milliseconds(100));
    const auto now = Clock::now();
    for (auto& [id, running] : running_) {
      if (now > running->deadline && !running->token.cancelled()) {
        StopReason expected = StopReason::kNone;
        running->reason.compare_exchange_strong(expected, StopReason::kTimeout);
        running->token.cancel();
        spdlog::warn("job {} exceeded its wall-time limit of {} s", id, options_.job_timeout_s);
      }
    }
  }
}

void JobQueue::run_job(JobRecord job, const std::shared_ptr<Running>& running) {
  spdlog::info("job {} started (attempt {})", job.id, job.attempts);
  const fs::path dir = job_dir(job.id);
  const fs::path work = dir / "work.partial";
  std::mutex job_mutex;  // callbacks may come from several pipeline threads
  nlohmann::json stages = nlohmann::json::parse(job.stages_json.empty() ? "[]" : job.stages_json);
  stages = nlohmann::json::array();  // a new attempt reruns every stage
  job.stages_json = "[]";
  job.error_code.clear();
  job.error_message.clear();
  job.error_stage.clear();
  auto last_progress = Clock::now() - std::chrono::hours(1);
  std::shared_ptr<const PolygonSoup> last_mesh;

  try {
    v1::JobSpec spec;
    if (!spec.ParseFromString(job.spec)) throw InternalError("job", "stored spec is unreadable");
    pipeline::Params params;
    params.max_voxels = options_.max_voxels;
    if (options_.job_threads > 0) params.threads = options_.job_threads;
    for (const auto& [key, value] : spec.parameters()) pipeline::apply(params, key, value);
    for (const auto& s : spec.seeds()) params.seeds.push_back(to_seed(s));

    pipeline::Input input;
    const fs::path upload = blob_dir_ / job.input_file;
    if (spec.has_raw()) {
      const std::string bytes = read_all(upload);
      volume::ReadOptions read_options;
      read_options.max_voxels = options_.max_voxels;
      input.volume = std::make_shared<Volume>(volume::from_raw(
          raw_header(spec.raw()),
          std::span(reinterpret_cast<const std::byte*>(bytes.data()), bytes.size()),
          read_options));
    } else if (spec.file_encoding() == v1::DICOM_ZIP) {
      std::error_code ec;
      fs::remove_all(work, ec);
      ZipLimits limits;
      limits.max_total_bytes = std::max<int64_t>(options_.max_voxels * 8, int64_t{1} << 30);
      extract_zip(upload, work / "dicom", limits);
      input.path = work / "dicom";
    } else {
      input.path = upload;
    }

    pipeline::Callbacks callbacks;
    callbacks.stage_started = [&](const std::string& stage, int number, int count) {
      std::lock_guard lock(job_mutex);
      job.current_stage = stage;
      job.progress = 0;
      v1::JobEvent e;
      auto* s = e.mutable_stage_started();
      s->set_stage(stage);
      s->set_number(number);
      s->set_count(count);
      emit(job.id, e, [&](const std::string& p) { return store_.update(job, p); });
      spdlog::info("job {} stage {} ({}/{}) started", job.id, stage, number, count);
    };
    callbacks.progress = [&](const std::string& stage, double fraction, std::string_view message) {
      std::lock_guard lock(job_mutex);
      job.progress = fraction;
      const auto now = Clock::now();
      if (now - last_progress < std::chrono::duration<double>(options_.progress_interval_s)) return;
      last_progress = now;
      v1::JobEvent e;
      auto* p = e.mutable_progress();
      p->set_stage(stage);
      p->set_fraction(fraction);
      p->set_message(std::string(message));
      emit(job.id, e, [&](const std::string& payload) { return store_.update(job, payload); });
    };
    callbacks.stage_finished = [&](const pipeline::StageReport& report) {
      std::lock_guard lock(job_mutex);
      job.progress = 1;
      stages.push_back({{"name", report.name},
                        {"seconds", report.seconds},
                        {"peak_rss_bytes", report.peak_rss_bytes},
                        {"stats", report.stats}});
      job.stages_json = stages.dump();
      v1::JobEvent e;
      auto* s = e.mutable_stage_finished()->mutable_summary();
      s->set_name(report.name);
      s->set_seconds(report.seconds);
      s->set_peak_rss_bytes(report.peak_rss_bytes);
      s->set_stats_json(report.stats.dump());
      emit(job.id, e, [&](const std::string& p) { return store_.update(job, p); });
      spdlog::info("job {} stage {} finished in {:.3f} s", job.id, report.name, report.seconds);
    };
    callbacks.artifact = [&](const pipeline::Artifact& artifact) {
      std::lock_guard lock(job_mutex);
      char prefix[8];
      std::snprintf(prefix, sizeof prefix, "%02d-", artifact.number);
      ArtifactRecord record;
      record.job_id = job.id;
      record.stage = artifact.stage;
      record.number = artifact.number;
      fs::path final_path;
      if (artifact.kind == pipeline::Artifact::Kind::kMesh && artifact.mesh) {
        record.kind = v1::MESH;
        final_path = dir / (prefix + artifact.stage + ".ply");
        mesh::write(*artifact.mesh, partial_path(final_path));
        last_mesh = artifact.mesh;
      } else if (artifact.kind == pipeline::Artifact::Kind::kVolume && artifact.volume) {
        record.kind = v1::VOLUME;
        final_path = dir / (prefix + artifact.stage + ".mha");
        volume::write(*artifact.volume, partial_path(final_path));
      } else {
        record.kind = v1::JSON;
        final_path = dir / (prefix + artifact.stage + ".json");
        std::ofstream(partial_path(final_path)) << artifact.json.dump(1);
      }
      commit_file(partial_path(final_path), final_path);
      record.file = fs::relative(final_path, blob_dir_).string();
      record.bytes = static_cast<int64_t>(fs::file_size(final_path));
      record.sha256 = sha256_file(final_path);
      v1::JobEvent e;
      auto* info = e.mutable_artifact_ready()->mutable_artifact();
      info->set_stage(record.stage);
      info->set_number(record.number);
      info->set_kind(static_cast<v1::ArtifactKind>(record.kind));
      info->set_bytes(record.bytes);
      info->set_sha256(record.sha256);
      emit(job.id, e, [&](const std::string& p) {
        store_.add_artifact(record, p);
        return store_.last_sequence(job.id);
      });
    };

    pipeline::RunOptions run_options;
    run_options.until = spec.until();
    const pipeline::Result result =
        pipeline::run(input, params, run_options, callbacks, running->token);
    if (result.mesh && result.mesh != last_mesh) {
      pipeline::Artifact final_artifact;
      final_artifact.stage = "final";
      final_artifact.number = static_cast<int>(result.stages.size()) + 1;
      final_artifact.mesh = result.mesh;
      callbacks.artifact(final_artifact);
    }
    if (running->token.cancelled() && running->reason != StopReason::kNone)
      throw Cancelled(result.last_stage);
    job.state = JobState::kSucceeded;
  } catch (const Error& e) {
    job.error_stage = e.stage();
    job.error_message = e.message();
    job.error_code = std::string(angiomesh::to_string(e.code()));
    job.state = JobState::kFailed;
    if (e.code() == ErrorCode::kCancelled || running->token.cancelled()) {
      switch (running->reason.load()) {
        case StopReason::kTimeout:
          job.error_code = "DEADLINE_EXCEEDED";
          job.error_message = "the job ran longer than the limit of " +
                              std::to_string(options_.job_timeout_s) + " s";
          break;
        case StopReason::kShutdown: job.state = JobState::kQueued; break;
        default:
          job.state = JobState::kCancelled;
          job.error_code = "CANCELLED";
          job.error_message = "cancelled while running";
      }
    }
  } catch (const std::exception& e) {
    job.state = JobState::kFailed;
    job.error_code = "INTERNAL";
    job.error_message = e.what();
  }
  std::error_code ec;
  fs::remove_all(work, ec);

  if (job.state == JobState::kQueued) {
    job.progress = 0;
    v1::JobEvent e;
    e.mutable_requeued()->set_reason("the server is shutting down");
    emit(job.id, e, [&](const std::string& p) { return store_.update(job, p); });
    spdlog::info("job {} re-queued for shutdown", job.id);
    return;
  }
  job.finished_ms = now_unix_ms();
  emit(job.id, finished_event(job),
       [&](const std::string& p) { return store_.update(job, p); });
  if (job.state == JobState::kSucceeded) {
    spdlog::info("job {} succeeded", job.id);
  } else {
    spdlog::warn("job {} ended {}: {} {}", job.id,
                 job.state == JobState::kCancelled ? "CANCELLED" : "FAILED", job.error_code,
                 job.error_message);
  }
}

bool JobQueue::stop(std::chrono::milliseconds deadline) {
  {
    std::lock_guard lock(mutex_);
    if (stopping_ && workers_.empty()) return true;
    stopping_ = true;
    for (auto& [id, running] : running_) {
      StopReason expected = StopReason::kNone;
      running->reason.compare_exchange_strong(expected, StopReason::kShutdown);
      running->token.cancel();
    }
  }
  cv_.notify_all();
  bool drained = false;
  {
    std::unique_lock lock(mutex_);
    drained = cv_.wait_for(lock, deadline, [&] { return running_count_ == 0; });
  }
  if (!drained) {
    spdlog::warn("shutdown deadline passed with {} jobs still running; they are re-queued on "
                 "the next start", running_count_);
    for (auto& t : workers_) t.detach();
  } else {
    for (auto& t : workers_) t.join();
  }
  workers_.clear();
  if (monitor_.joinable()) monitor_.join();
  return drained;
}

}  // namespace angiomesh::server
