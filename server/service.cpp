#include "service.h"

#include "durable.h"
#include "status.h"

#include "angiomesh/mesh/io.h"
#include "angiomesh/pipeline/pipeline.h"
#include "angiomesh/skeleton/skeleton.h"
#include "angiomesh/volume/io.h"

#include "angiomesh/v1/meshing.grpc.pb.h"

#include <google/protobuf/io/coded_stream.h>
#include <google/protobuf/io/zero_copy_stream_impl_lite.h>
#include <grpcpp/grpcpp.h>
#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include <cmath>
#include <fstream>
#include <random>

namespace angiomesh::server {

namespace fs = std::filesystem;

namespace {

constexpr size_t kMaxChunk = size_t{1} << 20;

std::string random_id() {
  static thread_local std::mt19937_64 rng{std::random_device{}()};
  static constexpr char kHex[] = "0123456789abcdef";
  std::string id = "j";
  for (int i = 0; i < 24; ++i) id += kHex[rng() % 16];
  return id;
}

std::string deterministic(const google::protobuf::Message& message) {
  std::string out;
  {
    google::protobuf::io::StringOutputStream stream(&out);
    google::protobuf::io::CodedOutputStream coded(&stream);
    coded.SetSerializationDeterministic(true);
    message.SerializeToCodedStream(&coded);
  }
  return out;
}

std::string encoding_extension(const v1::JobSpec& spec) {
  if (spec.has_raw()) return ".raw";
  switch (spec.file_encoding()) {
    case v1::NIFTI: return ".nii";
    case v1::NIFTI_GZ: return ".nii.gz";
    case v1::NRRD: return ".nrrd";
    case v1::METAIMAGE: return ".mha";
    case v1::VTK: return ".vtk";
    case v1::DICOM_ZIP: return ".zip";
    case v1::SURFACE_STL: return ".stl";
    case v1::SURFACE_PLY: return ".ply";
    case v1::SURFACE_OBJ: return ".obj";
    case v1::SURFACE_OFF: return ".off";
    case v1::SURFACE_VTP: return ".vtp";
    default:
      throw InvalidInput("submit", "spec.file_encoding " + std::to_string(spec.file_encoding()) +
                                       " is unknown (NIFTI, NIFTI_GZ, NRRD, METAIMAGE, VTK, "
                                       "DICOM_ZIP, SURFACE_* or a raw header)");
  }
}

// Checks the first bytes of a file upload against its declared encoding.
void check_magic(const v1::JobSpec& spec, const std::string& head) {
  auto starts = [&](std::string_view prefix) { return head.rfind(prefix, 0) == 0; };
  auto fail = [&](const std::string& what) {
    std::string shown;
    for (char c : head.substr(0, 8)) {
      char buf[4];
      std::snprintf(buf, sizeof buf, "%02x", static_cast<unsigned char>(c));
      shown += buf;
    }
    throw InvalidInput("submit", "upload bytes 0.." + std::to_string(std::min<size_t>(8, head.size())) +
                                     " (" + shown + ") do not start a " + what);
  };
  switch (spec.file_encoding()) {
    case v1::NIFTI: {
      if (head.size() < 4) fail("NIfTI header (sizeof_hdr 348 or 540)");
      uint32_t v = 0;
      std::memcpy(&v, head.data(), 4);
      const uint32_t swapped = __builtin_bswap32(v);
      if (v != 348 && v != 540 && swapped != 348 && swapped != 540)
        fail("NIfTI header (sizeof_hdr 348 or 540)");
      break;
    }
    case v1::NIFTI_GZ:
      if (!starts("\x1f\x8b")) fail("gzip stream (1f8b)");
      break;
    case v1::NRRD:
      if (!starts("NRRD")) fail("NRRD file (\"NRRD\")");
      break;
    case v1::VTK:
      if (!starts("# vtk DataFile")) fail("legacy VTK file (\"# vtk DataFile\")");
      break;
    case v1::DICOM_ZIP:
      if (!starts("PK\x03\x04")) fail("zip archive (\"PK\\3\\4\")");
      break;
    case v1::METAIMAGE:
      if (head.empty() || !std::isalpha(static_cast<unsigned char>(head[0])))
        fail("MetaImage text header");
      break;
    case v1::SURFACE_PLY:
      if (!starts("ply")) fail("PLY file (\"ply\")");
      break;
    default: break;
  }
}

int64_t raw_bytes_expected(const v1::RawVolumeHeader& raw, int64_t max_voxels) {
  if (raw.dims_size() != 3)
    throw InvalidInput("submit", "spec.raw.dims has " + std::to_string(raw.dims_size()) +
                                     " values, expected 3");
  int64_t voxels = 1;
  for (int i = 0; i < 3; ++i) {
    if (raw.dims(i) < 1)
      throw InvalidInput("submit", "spec.raw.dims[" + std::to_string(i) + "] = " +
                                       std::to_string(raw.dims(i)) + ", must be >= 1");
    if (voxels > max_voxels / raw.dims(i) + 1) voxels = max_voxels + 1;
    else voxels *= raw.dims(i);
  }
  if (voxels > max_voxels)
    throw ResourceExhausted("submit", "spec.raw.dims " + std::to_string(raw.dims(0)) + "x" +
                                          std::to_string(raw.dims(1)) + "x" +
                                          std::to_string(raw.dims(2)) + " exceed the limit of " +
                                          std::to_string(max_voxels) + " voxels");
  if (raw.spacing_size() != 0 && raw.spacing_size() != 3)
    throw InvalidInput("submit", "spec.raw.spacing needs 0 or 3 values");
  for (int i = 0; i < raw.spacing_size(); ++i)
    if (!(raw.spacing(i) > 0) || !std::isfinite(raw.spacing(i)))
      throw InvalidInput("submit", "spec.raw.spacing[" + std::to_string(i) + "] = " +
                                       std::to_string(raw.spacing(i)) + ", must be finite > 0");
  if (raw.origin_size() != 0 && raw.origin_size() != 3)
    throw InvalidInput("submit", "spec.raw.origin needs 0 or 3 values");
  if (raw.direction_size() != 0 && raw.direction_size() != 9)
    throw InvalidInput("submit", "spec.raw.direction needs 0 or 9 values");
  static const std::map<int, int> kSizes = {{v1::UINT8, 1}, {v1::INT8, 1}, {v1::UINT16, 2},
                                            {v1::INT16, 2}, {v1::UINT32, 4}, {v1::INT32, 4},
                                            {v1::FLOAT32, 4}, {v1::FLOAT64, 8}};
  const auto it = kSizes.find(raw.type());
  if (it == kSizes.end())
    throw InvalidInput("submit", "spec.raw.type " + std::to_string(raw.type()) +
                                     " is not a scalar type (UINT8 … FLOAT64)");
  return voxels * it->second;
}

void validate_spec(const v1::JobSpec& spec) {
  if (spec.priority() < 0 || spec.priority() > 9)
    throw InvalidInput("submit", "spec.priority = " + std::to_string(spec.priority()) +
                                     ", valid range 0..9");
  if (spec.idempotency_key().size() > 128)
    throw InvalidInput("submit", "spec.idempotency_key is longer than 128 characters");
  if (spec.labels_size() > 32) throw InvalidInput("submit", "spec.labels: more than 32 labels");
  for (const auto& [k, v] : spec.labels())
    if (k.empty() || k.size() > 256 || v.size() > 256)
      throw InvalidInput("submit", "spec.labels: key '" + k.substr(0, 40) +
                                       "' must be 1..256 characters, value <= 256");
  pipeline::Params params;
  for (const auto& [k, v] : spec.parameters()) pipeline::apply(params, k, v);
  for (int i = 0; i < spec.seeds_size(); ++i) {
    const auto& s = spec.seeds(i);
    if (!std::isfinite(s.x()) || !std::isfinite(s.y()) || !std::isfinite(s.z()))
      throw InvalidInput("submit", "spec.seeds[" + std::to_string(i) + "] is not finite");
  }
  if (!spec.until().empty()) {
    const auto names = pipeline::stage_names();
    if (std::find(names.begin(), names.end(), spec.until()) == names.end()) {
      std::string list;
      for (const auto& n : names) list += (list.empty() ? "" : ", ") + n;
      throw InvalidInput("submit", "spec.until '" + spec.until() + "' is not a stage (" + list + ")");
    }
  }
  if (!spec.has_raw() && spec.file_encoding() == v1::FILE_ENCODING_UNSPECIFIED)
    throw InvalidInput("submit", "spec names no volume: set file_encoding or raw");
}

class Service final : public v1::Meshing::CallbackService {
 public:
  Service(JobQueue& queue, ServiceOptions options)
      : queue_(queue), options_(std::move(options)), executor_(options_.io_threads),
        stage_names_(pipeline::stage_names()) {}

  JobQueue& queue() { return queue_; }
  Executor& executor() { return executor_; }
  const ServiceOptions& options() const { return options_; }

  // The caller's tenant; throws Unauthenticated.
  std::string tenant(grpc::CallbackServerContext* context) const {
    if (options_.tokens.empty()) return "";
    const auto& metadata = context->client_metadata();
    const auto it = metadata.find("authorization");
    if (it == metadata.end()) throw Unauthenticated("missing 'authorization: Bearer <token>'");
    const std::string value(it->second.data(), it->second.size());
    if (value.rfind("Bearer ", 0) != 0)
      throw Unauthenticated("the authorization metadata is not 'Bearer <token>'");
    const auto t = options_.tokens.find(value.substr(7));
    if (t == options_.tokens.end()) throw Unauthenticated("unknown bearer token");
    return t->second;
  }

  v1::Job to_proto(const JobRecord& r) {
    v1::Job job;
    job.set_job_id(r.id);
    job.set_state(static_cast<v1::JobState>(r.state));
    job.set_priority(r.priority);
    v1::JobSpec spec;
    spec.ParseFromString(r.spec);
    *job.mutable_labels() = spec.labels();
    *job.mutable_parameters() = spec.parameters();
    job.set_until(spec.until());
    job.set_idempotency_key(r.idempotency_key);
    job.set_created_unix_ms(r.created_ms);
    job.set_started_unix_ms(r.started_ms);
    job.set_finished_unix_ms(r.finished_ms);
    job.set_queue_position(r.state == JobState::kQueued ? queue_.queue_position(r) : -1);
    job.set_current_stage(r.current_stage);
    job.set_progress(r.progress);
    try {
      for (const auto& s : nlohmann::json::parse(r.stages_json)) {
        auto* summary = job.add_stages();
        summary->set_name(s.value("name", ""));
        summary->set_seconds(s.value("seconds", 0.0));
        summary->set_peak_rss_bytes(s.value("peak_rss_bytes", int64_t{0}));
        summary->set_stats_json(s.contains("stats") ? s["stats"].dump() : "{}");
      }
    } catch (const nlohmann::json::exception&) {
    }
    for (const auto& a : queue_.artifacts(r.id)) {
      auto* info = job.add_artifacts();
      info->set_stage(a.stage);
      info->set_number(a.number);
      info->set_kind(static_cast<v1::ArtifactKind>(a.kind));
      info->set_bytes(a.bytes);
      info->set_sha256(a.sha256);
    }
    job.set_error_code(r.error_code);
    job.set_error_message(r.error_message);
    job.set_error_stage(r.error_stage);
    job.set_input_bytes(r.input_bytes);
    job.set_input_sha256(r.input_sha256);
    job.set_attempts(r.attempts);
    job.set_last_sequence(queue_.last_sequence(r.id));
    for (const auto& n : stage_names_) job.add_stage_names(n);
    return job;
  }

  // Runs `work` on the executor and finishes the unary call with its status.
  grpc::ServerUnaryReactor* unary(grpc::CallbackServerContext* context,
                                  std::function<void(const std::string& tenant)> work) {
    auto* reactor = context->DefaultReactor();
    executor_.post([this, context, reactor, work = std::move(work)] {
      grpc::Status status;
      try {
        work(tenant(context));
      } catch (const std::exception& e) {
        status = to_status(e);
      }
      reactor->Finish(status);
    });
    return reactor;
  }

  grpc::ServerReadReactor<v1::SubmitJobRequest>* SubmitJob(grpc::CallbackServerContext* context,
                                                           v1::Job* reply) override;

  grpc::ServerUnaryReactor* GetJob(grpc::CallbackServerContext* context,
                                   const v1::GetJobRequest* request, v1::Job* reply) override {
    return unary(context, [=, this](const std::string& t) {
      *reply = to_proto(queue_.get(request->job_id(), t));
    });
  }

  grpc::ServerUnaryReactor* ListJobs(grpc::CallbackServerContext* context,
                                     const v1::ListJobsRequest* request,
                                     v1::ListJobsResponse* reply) override {
    return unary(context, [=, this](const std::string& t) {
      JobFilter filter;
      filter.tenant = t;
      if (request->page_size() < 0 || request->page_size() > 1000)
        throw InvalidInput("list", "page_size = " + std::to_string(request->page_size()) +
                                       ", valid range 1..1000 (0 = 100)");
      filter.limit = request->page_size() == 0 ? 100 : request->page_size();
      for (int s : request->states())
        if (s != v1::JOB_STATE_UNSPECIFIED) filter.states.push_back(static_cast<JobState>(s));
      for (const auto& [k, v] : request->labels()) filter.labels[k] = v;
      if (!request->page_token().empty()) {
        try {
          filter.before_order = std::stoll(request->page_token());
        } catch (const std::exception&) {
          throw InvalidInput("list", "page_token '" + request->page_token() + "' is not valid");
        }
      }
      const auto jobs = queue_.list(filter);
      for (const auto& j : jobs) *reply->add_jobs() = to_proto(j);
      if (static_cast<int>(jobs.size()) == filter.limit)
        reply->set_next_page_token(std::to_string(jobs.back().order));
    });
  }

  grpc::ServerUnaryReactor* CancelJob(grpc::CallbackServerContext* context,
                                      const v1::CancelJobRequest* request,
                                      v1::Job* reply) override {
    return unary(context, [=, this](const std::string& t) {
      queue_.cancel(request->job_id(), t);
      *reply = to_proto(queue_.get(request->job_id(), t));
    });
  }

  grpc::ServerUnaryReactor* DeleteJob(grpc::CallbackServerContext* context,
                                      const v1::DeleteJobRequest* request,
                                      v1::DeleteJobResponse*) override {
    return unary(context,
                 [=, this](const std::string& t) { queue_.remove(request->job_id(), t); });
  }

  grpc::ServerWriteReactor<v1::JobEvent>* WatchJob(grpc::CallbackServerContext* context,
                                                   const v1::WatchJobRequest* request) override;
  grpc::ServerWriteReactor<v1::ArtifactChunk>* GetArtifact(
      grpc::CallbackServerContext* context, const v1::GetArtifactRequest* request) override;

 private:
  JobQueue& queue_;
  ServiceOptions options_;
  Executor executor_;
  std::vector<std::string> stage_names_;
};

// ------------------------------------------------------------------------------ SubmitJob

class SubmitReactor final : public grpc::ServerReadReactor<v1::SubmitJobRequest> {
 public:
  SubmitReactor(Service& service, grpc::CallbackServerContext* context, v1::Job* reply)
      : service_(service), reply_(reply) {
    try {
      tenant_ = service_.tenant(context);
    } catch (const std::exception& e) {
      Finish(to_status(e));
      return;
    }
    StartRead(&request_);
  }

  void OnReadDone(bool ok) override {
    if (!ok) {
      service_.executor().post([this] {
        fail(InvalidInput("submit", "the upload stream ended after " + std::to_string(received_) +
                                        " bytes without an end message (truncated)"));
      });
      return;
    }
    service_.executor().post([this] {
      try {
        if (handle()) StartRead(&request_);
      } catch (const std::exception& e) {
        fail(e);
      }
    });
  }

  void OnDone() override { delete this; }

 private:
  void fail(const std::exception& e) {
    file_.reset();
    std::error_code ec;
    if (!job_id_.empty()) fs::remove_all(service_.queue().job_dir(job_id_), ec);
    const grpc::Status status = to_status(e);
    spdlog::info("upload rejected: {}", status.error_message());
    Finish(status);
  }

  // Returns true to read the next message.
  bool handle() {
    switch (request_.message_case()) {
      case v1::SubmitJobRequest::kSpec: return on_spec();
      case v1::SubmitJobRequest::kChunk: return on_chunk();
      case v1::SubmitJobRequest::kEnd: return on_end();
      default: throw InvalidInput("submit", "message " + std::to_string(messages_) + " is empty");
    }
  }

  bool on_spec() {
    if (has_spec_) throw InvalidInput("submit", "a second spec message arrived");
    has_spec_ = true;
    spec_ = std::move(*request_.mutable_spec());
    validate_spec(spec_);
    const auto& opts = service_.options();
    if (spec_.total_bytes() > opts.max_upload_bytes)
      throw ResourceExhausted("submit", "spec.total_bytes " + std::to_string(spec_.total_bytes()) +
                                            " exceeds the upload limit of " +
                                            std::to_string(opts.max_upload_bytes) + " bytes");
    if (spec_.has_raw()) {
      expected_ = raw_bytes_expected(spec_.raw(), opts.max_voxels);
      if (expected_ > opts.max_upload_bytes)
        throw ResourceExhausted("submit", "raw volume of " + std::to_string(expected_) +
                                              " bytes exceeds the upload limit of " +
                                              std::to_string(opts.max_upload_bytes) + " bytes");
      if (spec_.total_bytes() != 0 && spec_.total_bytes() != expected_)
        throw InvalidInput("submit", "spec.total_bytes " + std::to_string(spec_.total_bytes()) +
                                         " does not match the raw header (dims x type = " +
                                         std::to_string(expected_) + " bytes)");
    }
    extension_ = encoding_extension(spec_);
    job_id_ = random_id();
    const fs::path dir = service_.queue().job_dir(job_id_);
    fs::create_directories(dir);
    file_ = std::make_unique<DurableFile>(dir / ("input" + extension_));
    return true;
  }

  bool on_chunk() {
    if (!has_spec_) throw InvalidInput("submit", "the first message must be the spec");
    const std::string& chunk = request_.chunk();
    if (chunk.size() > kMaxChunk)
      throw InvalidInput("submit", "chunk at byte offset " + std::to_string(received_) + " has " +
                                       std::to_string(chunk.size()) + " bytes (max 1 MiB)");
    const auto& opts = service_.options();
    if (received_ + static_cast<int64_t>(chunk.size()) > opts.max_upload_bytes)
      throw ResourceExhausted("submit", "the upload exceeds the limit of " +
                                            std::to_string(opts.max_upload_bytes) + " bytes at byte offset " +
                                            std::to_string(received_));
    if (expected_ > 0 && received_ + static_cast<int64_t>(chunk.size()) > expected_)
      throw InvalidInput("submit", "raw voxel data runs past the " + std::to_string(expected_) +
                                       " bytes of the header (dims x type) at byte offset " +
                                       std::to_string(expected_));
    if (spec_.total_bytes() > 0 && received_ + static_cast<int64_t>(chunk.size()) > spec_.total_bytes())
      throw InvalidInput("submit", "the upload runs past spec.total_bytes " +
                                       std::to_string(spec_.total_bytes()));
    if (!spec_.has_raw() && head_.size() < 16) {
      head_ += chunk.substr(0, 16 - head_.size());
      if (head_.size() >= 16) check_magic(spec_, head_);
    }
    file_->append(chunk.data(), chunk.size());
    sha_.update(chunk.data(), chunk.size());
    received_ += static_cast<int64_t>(chunk.size());
    ++messages_;
    return true;
  }

  bool on_end() {
    if (!has_spec_) throw InvalidInput("submit", "the first message must be the spec");
    if (received_ == 0) throw InvalidInput("submit", "the upload is empty");
    if (!spec_.has_raw() && head_.size() < 16) check_magic(spec_, head_);
    const std::string actual = sha_.hex();
    if (request_.end().sha256() != actual)
      throw InvalidInput("submit", "checksum mismatch: end.sha256 is '" + request_.end().sha256() +
                                       "' but the " + std::to_string(received_) +
                                       " bytes received hash to " + actual);
    if (expected_ > 0 && received_ != expected_)
      throw InvalidInput("submit", "raw voxel data has " + std::to_string(received_) +
                                       " bytes but the header (dims x type) needs " +
                                       std::to_string(expected_));
    if (spec_.total_bytes() > 0 && received_ != spec_.total_bytes())
      throw InvalidInput("submit", "the upload has " + std::to_string(received_) +
                                       " bytes but spec.total_bytes is " +
                                       std::to_string(spec_.total_bytes()));
    file_->commit();
    file_.reset();
    JobRecord job;
    job.id = job_id_;
    job.tenant = tenant_;
    job.priority = spec_.priority();
    job.spec = deterministic(spec_);
    job.labels = {spec_.labels().begin(), spec_.labels().end()};
    job.idempotency_key = spec_.idempotency_key();
    job.fingerprint = sha256_hex(job.spec + actual);
    job.input_file = job_id_ + "/input" + extension_;
    job.input_bytes = received_;
    job.input_sha256 = actual;
    const SubmitResult result = service_.queue().submit(job);  // durable when it returns
    if (result.existing) job_id_.clear();  // the folder is gone with the duplicate upload
    *reply_ = service_.to_proto(result.job);
    Finish(grpc::Status::OK);
    return false;
  }

  Service& service_;
  v1::Job* reply_;
  std::string tenant_;
  v1::SubmitJobRequest request_;
  v1::JobSpec spec_;
  bool has_spec_ = false;
  std::string job_id_, extension_, head_;
  std::unique_ptr<DurableFile> file_;
  Sha256 sha_;
  int64_t received_ = 0, expected_ = 0;
  int messages_ = 0;
};

grpc::ServerReadReactor<v1::SubmitJobRequest>* Service::SubmitJob(
    grpc::CallbackServerContext* context, v1::Job* reply) {
  return new SubmitReactor(*this, context, reply);
}

// ------------------------------------------------------------------------------- WatchJob

class WatchReactor final : public grpc::ServerWriteReactor<v1::JobEvent> {
 public:
  WatchReactor(Service& service, grpc::CallbackServerContext* context,
               const v1::WatchJobRequest& request)
      : shared_(std::make_shared<Shared>()) {
    shared_->reactor = this;
    auto s = shared_;
    std::lock_guard lock(s->mutex);
    std::string tenant;
    try {
      tenant = service.tenant(context);
    } catch (const std::exception& e) {
      finished_ = true;
      Finish(to_status(e));
      return;
    }
    sub_ = service.queue().subscribe(request.job_id(), tenant, request.after_sequence(), [s] {
      std::lock_guard l(s->mutex);
      if (s->reactor) s->reactor->pump();
    });
    pump();
  }

  void OnWriteDone(bool ok) override {
    auto s = shared_;
    std::lock_guard lock(s->mutex);
    writing_ = false;
    if (!ok) {
      finish(grpc::Status(grpc::StatusCode::CANCELLED, "the watcher went away"));
      return;
    }
    pump();
  }

  void OnCancel() override {
    auto s = shared_;
    std::lock_guard lock(s->mutex);
    if (!writing_) finish(grpc::Status(grpc::StatusCode::CANCELLED, "the watcher went away"));
  }

  void OnDone() override {
    {
      auto s = shared_;
      std::lock_guard lock(s->mutex);
      s->reactor = nullptr;
    }
    if (sub_) sub_->close();
    delete this;
  }

 private:
  struct Shared {
    std::recursive_mutex mutex;
    WatchReactor* reactor = nullptr;
  };

  void finish(const grpc::Status& status) {
    if (finished_) return;
    finished_ = true;
    if (sub_) sub_->close();
    Finish(status);
  }

  // Called with shared_->mutex held.
  void pump() {
    if (writing_ || finished_) return;
    Subscription::Item item = sub_->next();
    switch (item.kind) {
      case Subscription::Kind::kEvent:
        event_ = std::move(item.event);
        writing_ = true;
        StartWrite(&event_);
        break;
      case Subscription::Kind::kEnd: finish(to_status(item.error)); break;
      case Subscription::Kind::kPending: break;
    }
  }

  std::shared_ptr<Shared> shared_;
  std::shared_ptr<Subscription> sub_;
  v1::JobEvent event_;
  bool writing_ = false;
  bool finished_ = false;
};

grpc::ServerWriteReactor<v1::JobEvent>* Service::WatchJob(grpc::CallbackServerContext* context,
                                                          const v1::WatchJobRequest* request) {
  return new WatchReactor(*this, context, *request);
}

// ---------------------------------------------------------------------------- GetArtifact

class ArtifactReactor final : public grpc::ServerWriteReactor<v1::ArtifactChunk> {
 public:
  ArtifactReactor(Service& service, grpc::CallbackServerContext* context,
                  const v1::GetArtifactRequest& request)
      : service_(service), request_(request) {
    std::string tenant;
    try {
      tenant = service.tenant(context);
    } catch (const std::exception& e) {
      Finish(to_status(e));
      return;
    }
    service_.executor().post([this, tenant] {
      try {
        prepare(tenant);
        StartWrite(&chunk_);
      } catch (const std::exception& e) {
        Finish(to_status(e));
      }
    });
  }

  void OnWriteDone(bool ok) override {
    if (!ok) {
      Finish(grpc::Status(grpc::StatusCode::CANCELLED, "the client went away"));
      return;
    }
    service_.executor().post([this] {
      try {
        if (next_chunk()) StartWrite(&chunk_);
        else Finish(grpc::Status::OK);
      } catch (const std::exception& e) {
        Finish(to_status(e));
      }
    });
  }

  void OnDone() override {
    in_.close();
    std::error_code ec;
    if (!temp_.empty()) fs::remove(temp_, ec);
    delete this;
  }

 private:
  void prepare(const std::string& tenant) {
    JobQueue& queue = service_.queue();
    const JobRecord job = queue.get(request_.job_id(), tenant);
    const auto artifacts = queue.artifacts(job.id);
    const ArtifactRecord* chosen = nullptr;
    if (request_.stage().empty()) {
      if (job.state != JobState::kSucceeded)
        throw Error(ErrorCode::kNotFound, "artifact",
                    "job " + job.id + " has no final mesh (it did not succeed); ask for a stage");
      for (const auto& a : artifacts)
        if (a.kind == v1::MESH) chosen = &a;
    } else {
      for (const auto& a : artifacts)
        if (a.stage == request_.stage()) chosen = &a;
    }
    if (!chosen) {
      std::string list;
      for (const auto& a : artifacts) list += (list.empty() ? "" : ", ") + a.stage;
      throw Error(ErrorCode::kNotFound, "artifact",
                  "job " + job.id + " has no artifact '" + request_.stage() + "' (has: " +
                      (list.empty() ? "none" : list) + ")");
    }
    const fs::path stored = queue.blob_dir() / chosen->file;
    v1::ArtifactFormat format = request_.format();
    std::string extension = stored.extension().string();
    fs::path source = stored;
    if (chosen->kind == v1::MESH) {
      static const std::map<v1::ArtifactFormat, std::string> kMesh = {
          {v1::FORMAT_OBJ, ".obj"}, {v1::FORMAT_OFF, ".off"}, {v1::FORMAT_VTK, ".vtk"},
          {v1::FORMAT_STL, ".stl"}};
      if (format == v1::ARTIFACT_FORMAT_UNSPECIFIED) format = v1::FORMAT_PLY;
      if (format == v1::FORMAT_PROTO_MESH) {
        const PolygonSoup soup = mesh::read(stored);
        v1::Mesh m;
        for (const auto& p : soup.points) {
          m.add_points(p.x());
          m.add_points(p.y());
          m.add_points(p.z());
        }
        for (const auto& f : soup.faces) {
          m.add_face_sizes(static_cast<int32_t>(f.size()));
          for (int32_t i : f) m.add_face_indices(i);
        }
        for (const auto& [name, values] : soup.face_ints)
          (*m.mutable_face_properties())[name].mutable_values()->Add(values.begin(), values.end());
        memory_ = m.SerializeAsString();
        use_memory_ = true;
        extension = ".pb";
      } else if (kMesh.count(format)) {
        extension = kMesh.at(format);
        temp_ = queue.options().data_dir / "tmp" / (random_id() + ".partial" + extension);
        fs::create_directories(temp_.parent_path());
        mesh::write(mesh::read(stored), temp_);
        source = temp_;
      } else if (format != v1::FORMAT_PLY) {
        throw InvalidInput("artifact", "format " + v1::ArtifactFormat_Name(format) +
                                           " is not available for a mesh (OBJ, PLY, OFF, VTK, "
                                           "STL, PROTO_MESH)");
      }
    } else if (chosen->kind == v1::JSON && chosen->stage == "skeleton" &&
               format == v1::FORMAT_VTK) {
      // The skeleton as a VTK polyline with per-node and per-edge radii.
      std::ifstream in(stored);
      memory_ = skeleton::to_vtk(skeleton::from_json(nlohmann::json::parse(in)));
      use_memory_ = true;
      extension = ".vtk";
    } else {
      const v1::ArtifactFormat native =
          chosen->kind == v1::VOLUME ? v1::FORMAT_MHA : v1::FORMAT_JSON_DOCUMENT;
      if (format != v1::ARTIFACT_FORMAT_UNSPECIFIED && format != native)
        throw InvalidInput("artifact", "format " + v1::ArtifactFormat_Name(format) +
                                           " is not available for this artifact (only " +
                                           v1::ArtifactFormat_Name(native) + ")");
      format = native;
    }
    if (!use_memory_) {
      in_.open(source, std::ios::binary);
      if (!in_) throw InternalError("artifact", "artifact file of job " + job.id + " is missing");
    }
    auto* header = chunk_.mutable_header();
    auto* info = header->mutable_artifact();
    info->set_stage(chosen->stage);
    info->set_number(chosen->number);
    info->set_kind(static_cast<v1::ArtifactKind>(chosen->kind));
    info->set_bytes(chosen->bytes);
    info->set_sha256(chosen->sha256);
    header->set_format(format);
    header->set_file_extension(extension);
  }

  bool next_chunk() {
    chunk_.Clear();
    std::string data;
    if (use_memory_) {
      data = memory_.substr(offset_, kMaxChunk);
      offset_ += data.size();
    } else if (in_) {
      data.resize(kMaxChunk);
      in_.read(data.data(), static_cast<std::streamsize>(data.size()));
      data.resize(static_cast<size_t>(in_.gcount()));
    }
    if (!data.empty()) {
      sha_.update(data.data(), data.size());
      sent_ += static_cast<int64_t>(data.size());
      chunk_.set_data(std::move(data));
      return true;
    }
    if (trailer_sent_) return false;
    trailer_sent_ = true;
    chunk_.mutable_trailer()->set_bytes(sent_);
    chunk_.mutable_trailer()->set_sha256(sha_.hex());
    return true;
  }

  Service& service_;
  v1::GetArtifactRequest request_;
  v1::ArtifactChunk chunk_;
  std::ifstream in_;
  fs::path temp_;
  std::string memory_;
  bool use_memory_ = false;
  size_t offset_ = 0;
  Sha256 sha_;
  int64_t sent_ = 0;
  bool trailer_sent_ = false;
};

grpc::ServerWriteReactor<v1::ArtifactChunk>* Service::GetArtifact(
    grpc::CallbackServerContext* context, const v1::GetArtifactRequest* request) {
  return new ArtifactReactor(*this, context, *request);
}

}  // namespace

std::unique_ptr<grpc::Service> make_meshing_service(JobQueue& queue, ServiceOptions options) {
  return std::make_unique<Service>(queue, std::move(options));
}

std::map<std::string, std::string> read_tokens(const fs::path& path) {
  std::ifstream in(path);
  if (!in) throw InvalidInput("server", "cannot read the token file " + path.string());
  std::map<std::string, std::string> tokens;
  std::string line;
  int number = 0;
  while (std::getline(in, line)) {
    ++number;
    const auto hash = line.find('#');
    if (hash != std::string::npos) line.erase(hash);
    std::istringstream words(line);
    std::string tenant, token, extra;
    if (!(words >> tenant)) continue;
    if (!(words >> token) || (words >> extra))
      throw InvalidInput("server", path.string() + ":" + std::to_string(number) +
                                       ": expected '<tenant> <token>'");
    if (token.size() < 16)
      throw InvalidInput("server", path.string() + ":" + std::to_string(number) +
                                       ": tokens need at least 16 characters");
    tokens[token] = tenant;
  }
  if (tokens.empty()) throw InvalidInput("server", "the token file " + path.string() + " has no tokens");
  return tokens;
}

}  // namespace angiomesh::server
