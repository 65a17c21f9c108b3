// Remote commands of `angiomesh`: submit, watch, status, list, cancel, delete, fetch — a gRPC
// client of angiomesh-server (proto/angiomesh/v1/meshing.proto).
//
// Connection: --server HOST:PORT (or $ANGIOMESH_SERVER, default 127.0.0.1:50051), --token (or
// $ANGIOMESH_TOKEN), --tls with --tls-ca/--tls-cert/--tls-key (or $ANGIOMESH_TLS_CA, …).
// Exit codes (commands.h): 2 bad input or refused by the server, 3 server unreachable, 4 job
// FAILED, 5 job CANCELLED.
#include "commands.h"
#include "progress_display.h"

#include "angiomesh/pipeline/params.h"
#include "angiomesh/phantom/phantom.h"
#include "angiomesh/util/error.h"

#include "angiomesh/v1/meshing.grpc.pb.h"

#include <google/protobuf/util/json_util.h>
#include <grpcpp/generic/generic_stub.h>
#include <grpcpp/grpcpp.h>
#include <nlohmann/json.hpp>

#include <array>
#include <cstring>
#include <filesystem>
#include <future>
#include <fstream>
#include <iostream>
#include <thread>
#include <unistd.h>

namespace angiomesh::cli {
namespace {

namespace fs = std::filesystem;
namespace v1 = angiomesh::v1;

constexpr size_t kChunk = size_t{1} << 20;

// ------------------------------------------------------------------ SHA-256 and CRC-32
// Small self-contained implementations so the client needs no crypto library.

class Sha256 {
 public:
  void update(const void* data, size_t size) {
    const auto* p = static_cast<const unsigned char*>(data);
    length_ += size;
    while (size > 0) {
      const size_t take = std::min(size, 64 - fill_);
      std::memcpy(block_.data() + fill_, p, take);
      fill_ += take;
      p += take;
      size -= take;
      if (fill_ == 64) {
        compress();
        fill_ = 0;
      }
    }
  }
  std::string hex() {
    const uint64_t bits = length_ * 8;
    const unsigned char pad = 0x80;
    update(&pad, 1);
    const unsigned char zero = 0;
    while (fill_ != 56) update(&zero, 1);
    for (int i = 7; i >= 0; --i) {
      const auto b = static_cast<unsigned char>(bits >> (8 * i));
      update(&b, 1);
    }
    static constexpr char kHex[] = "0123456789abcdef";
    std::string out;
    for (uint32_t v : h_)
      for (int i = 7; i >= 0; --i) out += kHex[(v >> (4 * i)) & 15];
    return out;
  }

 private:
  static uint32_t rotr(uint32_t x, int n) { return (x >> n) | (x << (32 - n)); }
  void compress() {
    static constexpr uint32_t k[64] = {
        0x428a2f98, 0x71374491, 0xb5c0fbcf, 0xe9b5dba5, 0x3956c25b, 0x59f111f1, 0x923f82a4,
        0xab1c5ed5, 0xd807aa98, 0x12835b01, 0x243185be, 0x550c7dc3, 0x72be5d74, 0x80deb1fe,
        0x9bdc06a7, 0xc19bf174, 0xe49b69c1, 0xefbe4786, 0x0fc19dc6, 0x240ca1cc, 0x2de92c6f,
        0x4a7484aa, 0x5cb0a9dc, 0x76f988da, 0x983e5152, 0xa831c66d, 0xb00327c8, 0xbf597fc7,
        0xc6e00bf3, 0xd5a79147, 0x06ca6351, 0x14292967, 0x27b70a85, 0x2e1b2138, 0x4d2c6dfc,
        0x53380d13, 0x650a7354, 0x766a0abb, 0x81c2c92e, 0x92722c85, 0xa2bfe8a1, 0xa81a664b,
        0xc24b8b70, 0xc76c51a3, 0xd192e819, 0xd6990624, 0xf40e3585, 0x106aa070, 0x19a4c116,
        0x1e376c08, 0x2748774c, 0x34b0bcb5, 0x391c0cb3, 0x4ed8aa4a, 0x5b9cca4f, 0x682e6ff3,
        0x748f82ee, 0x78a5636f, 0x84c87814, 0x8cc70208, 0x90befffa, 0xa4506ceb, 0xbef9a3f7,
        0xc67178f2};
    uint32_t w[64];
    for (int i = 0; i < 16; ++i)
      w[i] = (uint32_t{block_[4 * i]} << 24) | (uint32_t{block_[4 * i + 1]} << 16) |
             (uint32_t{block_[4 * i + 2]} << 8) | uint32_t{block_[4 * i + 3]};
    for (int i = 16; i < 64; ++i) {
      const uint32_t s0 = rotr(w[i - 15], 7) ^ rotr(w[i - 15], 18) ^ (w[i - 15] >> 3);
      const uint32_t s1 = rotr(w[i - 2], 17) ^ rotr(w[i - 2], 19) ^ (w[i - 2] >> 10);
      w[i] = w[i - 16] + s0 + w[i - 7] + s1;
    }
    uint32_t a = h_[0], b = h_[1], c = h_[2], d = h_[3], e = h_[4], f = h_[5], g = h_[6],
             h = h_[7];
    for (int i = 0; i < 64; ++i) {
      const uint32_t t1 = h + (rotr(e, 6) ^ rotr(e, 11) ^ rotr(e, 25)) + ((e & f) ^ (~e & g)) +
                          k[i] + w[i];
      const uint32_t t2 = (rotr(a, 2) ^ rotr(a, 13) ^ rotr(a, 22)) + ((a & b) ^ (a & c) ^ (b & c));
      h = g;
      g = f;
      f = e;
      e = d + t1;
      d = c;
      c = b;
      b = a;
      a = t1 + t2;
    }
    const uint32_t add[8] = {a, b, c, d, e, f, g, h};
    for (int i = 0; i < 8; ++i) h_[i] += add[i];
  }
  std::array<uint32_t, 8> h_{0x6a09e667, 0xbb67ae85, 0x3c6ef372, 0xa54ff53a,
                             0x510e527f, 0x9b05688c, 0x1f83d9ab, 0x5be0cd19};
  std::array<unsigned char, 64> block_{};
  size_t fill_ = 0;
  uint64_t length_ = 0;
};

uint32_t crc32(const std::string& data) {
  uint32_t crc = 0xffffffffu;
  for (unsigned char c : data) {
    crc ^= c;
    for (int k = 0; k < 8; ++k) crc = (crc >> 1) ^ (0xedb88320u & (0u - (crc & 1u)));
  }
  return ~crc;
}

// A zip with stored entries of every regular file in `folder` (a DICOM series).
std::string zip_folder(const fs::path& folder) {
  std::string out, central;
  auto put16 = [](std::string& s, uint16_t v) {
    s += static_cast<char>(v & 0xff);
    s += static_cast<char>(v >> 8);
  };
  auto put32 = [&](std::string& s, uint32_t v) {
    put16(s, static_cast<uint16_t>(v & 0xffff));
    put16(s, static_cast<uint16_t>(v >> 16));
  };
  std::vector<fs::path> files;
  for (const auto& e : fs::directory_iterator(folder))
    if (e.is_regular_file()) files.push_back(e.path());
  std::sort(files.begin(), files.end());
  if (files.empty()) throw Exit{kBadInput, "folder " + folder.string() + " holds no files"};
  if (files.size() > 0xfffe) throw Exit{kBadInput, "too many files in " + folder.string()};
  for (const auto& path : files) {
    std::ifstream in(path, std::ios::binary);
    const std::string data{std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
    if (out.size() + data.size() > 0xf0000000u)
      throw Exit{kBadInput, "DICOM folder is over 4 GiB; zip it yourself (zip64 unsupported)"};
    const std::string name = path.filename().string();
    const uint32_t crc = crc32(data), offset = static_cast<uint32_t>(out.size());
    put32(out, 0x04034b50);
    put16(out, 20);
    put16(out, 0);
    put16(out, 0);
    put32(out, 0);
    put32(out, crc);
    put32(out, static_cast<uint32_t>(data.size()));
    put32(out, static_cast<uint32_t>(data.size()));
    put16(out, static_cast<uint16_t>(name.size()));
    put16(out, 0);
    out += name;
    out += data;
    put32(central, 0x02014b50);
    put16(central, 20);
    put16(central, 20);
    put16(central, 0);
    put16(central, 0);
    put32(central, 0);
    put32(central, crc);
    put32(central, static_cast<uint32_t>(data.size()));
    put32(central, static_cast<uint32_t>(data.size()));
    put16(central, static_cast<uint16_t>(name.size()));
    for (int i = 0; i < 4; ++i) put16(central, 0);
    put32(central, 0);
    put32(central, offset);
    central += name;
  }
  const uint32_t cd_offset = static_cast<uint32_t>(out.size());
  out += central;
  put32(out, 0x06054b50);
  put16(out, 0);
  put16(out, 0);
  put16(out, static_cast<uint16_t>(files.size()));
  put16(out, static_cast<uint16_t>(files.size()));
  put32(out, static_cast<uint32_t>(central.size()));
  put32(out, cd_offset);
  put16(out, 0);
  return out;
}

// ------------------------------------------------------------------------- connection

std::string env(const char* name, const std::string& fallback = "") {
  const char* v = std::getenv(name);
  return v && *v ? v : fallback;
}

std::string read_text(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw Exit{kBadInput, "cannot read " + path};
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

struct Connection {
  std::string server = env("ANGIOMESH_SERVER", "127.0.0.1:50051");
  std::string token = env("ANGIOMESH_TOKEN");
  bool tls = !env("ANGIOMESH_TLS").empty() && env("ANGIOMESH_TLS") != "0";
  std::string tls_ca = env("ANGIOMESH_TLS_CA");
  std::string tls_cert = env("ANGIOMESH_TLS_CERT");
  std::string tls_key = env("ANGIOMESH_TLS_KEY");
  std::string tls_server_name = env("ANGIOMESH_TLS_SERVER_NAME");
  double timeout_s = 30;   // connect / unary call deadline
  bool json = false;

  std::unique_ptr<v1::Meshing::Stub> stub() const { return v1::Meshing::NewStub(channel()); }
  std::shared_ptr<grpc::Channel> channel() const {
    std::shared_ptr<grpc::ChannelCredentials> creds = grpc::InsecureChannelCredentials();
    grpc::ChannelArguments args;
    args.SetMaxReceiveMessageSize(8 << 20);
    if (tls || !tls_ca.empty() || !tls_cert.empty()) {
      grpc::SslCredentialsOptions ssl;
      if (!tls_ca.empty()) ssl.pem_root_certs = read_text(tls_ca);
      if (!tls_cert.empty()) ssl.pem_cert_chain = read_text(tls_cert);
      if (!tls_key.empty()) ssl.pem_private_key = read_text(tls_key);
      creds = grpc::SslCredentials(ssl);
      if (!tls_server_name.empty()) args.SetSslTargetNameOverride(tls_server_name);
    }
    return grpc::CreateCustomChannel(server, creds, args);
  }
  void prepare(grpc::ClientContext& context, bool deadline = true) const {
    if (!token.empty()) context.AddMetadata("authorization", "Bearer " + token);
    if (deadline)
      context.set_deadline(std::chrono::system_clock::now() +
                           std::chrono::milliseconds(static_cast<int64_t>(timeout_s * 1000)));
  }
};

void add_connection_options(CLI::App* cmd, Connection& c) {
  cmd->add_option("--server", c.server, "Server HOST:PORT ($ANGIOMESH_SERVER)")
      ->capture_default_str();
  cmd->add_option("--token", c.token, "Bearer token ($ANGIOMESH_TOKEN)");
  cmd->add_flag("--tls", c.tls, "Use TLS with the system roots ($ANGIOMESH_TLS=1)");
  cmd->add_option("--tls-ca", c.tls_ca, "PEM CA bundle to verify the server ($ANGIOMESH_TLS_CA)");
  cmd->add_option("--tls-cert", c.tls_cert, "PEM client certificate for mutual TLS");
  cmd->add_option("--tls-key", c.tls_key, "PEM client key for mutual TLS");
  cmd->add_option("--tls-server-name", c.tls_server_name, "Expected server name in its cert");
  cmd->add_option("--timeout", c.timeout_s, "Deadline of each call, seconds")->capture_default_str();
  cmd->add_flag("--json", c.json, "Machine-readable JSON output");
}

bool unreachable(const grpc::Status& s) {
  return s.error_code() == grpc::StatusCode::UNAVAILABLE ||
         s.error_code() == grpc::StatusCode::DEADLINE_EXCEEDED;
}

[[noreturn]] void fail(const grpc::Status& s, const Connection& c) {
  static const std::map<grpc::StatusCode, const char*> kNames = {
      {grpc::StatusCode::CANCELLED, "CANCELLED"},
      {grpc::StatusCode::UNKNOWN, "UNKNOWN"},
      {grpc::StatusCode::INVALID_ARGUMENT, "INVALID_ARGUMENT"},
      {grpc::StatusCode::DEADLINE_EXCEEDED, "DEADLINE_EXCEEDED"},
      {grpc::StatusCode::NOT_FOUND, "NOT_FOUND"},
      {grpc::StatusCode::ALREADY_EXISTS, "ALREADY_EXISTS"},
      {grpc::StatusCode::PERMISSION_DENIED, "PERMISSION_DENIED"},
      {grpc::StatusCode::RESOURCE_EXHAUSTED, "RESOURCE_EXHAUSTED"},
      {grpc::StatusCode::FAILED_PRECONDITION, "FAILED_PRECONDITION"},
      {grpc::StatusCode::UNIMPLEMENTED, "UNIMPLEMENTED"},
      {grpc::StatusCode::INTERNAL, "INTERNAL"},
      {grpc::StatusCode::UNAVAILABLE, "UNAVAILABLE"},
      {grpc::StatusCode::UNAUTHENTICATED, "UNAUTHENTICATED"}};
  const auto it = kNames.find(s.error_code());
  const std::string name = it == kNames.end() ? "ERROR" : it->second;
  if (unreachable(s))
    throw Exit{kUnreachable, "server " + c.server + " unreachable (" + name + ": " +
                                 s.error_message() + ")"};
  switch (s.error_code()) {
    case grpc::StatusCode::INVALID_ARGUMENT:
    case grpc::StatusCode::NOT_FOUND:
    case grpc::StatusCode::RESOURCE_EXHAUSTED:
    case grpc::StatusCode::FAILED_PRECONDITION:
    case grpc::StatusCode::ALREADY_EXISTS:
    case grpc::StatusCode::UNAUTHENTICATED:
    case grpc::StatusCode::PERMISSION_DENIED:
      throw Exit{kBadInput, name + ": " + s.error_message()};
    default: throw Exit{kInternal, name + ": " + s.error_message()};
  }
}

std::string to_json(const google::protobuf::Message& m) {
  google::protobuf::util::JsonPrintOptions options;
  options.preserve_proto_field_names = true;
  options.always_print_primitive_fields = true;
  std::string out;
  (void)google::protobuf::util::MessageToJsonString(m, &out, options);
  return out;
}

int exit_code_for(v1::JobState state) {
  switch (state) {
    case v1::SUCCEEDED: return kOk;
    case v1::FAILED: return kJobFailed;
    case v1::CANCELLED: return kJobCancelled;
    default: return kOk;
  }
}

std::string stats_summary(const std::string& stats_json) {
  try {
    const auto stats = nlohmann::json::parse(stats_json);
    std::string out;
    int shown = 0;
    for (const auto& [k, v] : stats.items()) {
      if (!v.is_primitive() || shown == 4) continue;
      out += (shown++ ? ", " : "") + k + "=" + v.dump();
    }
    return out;
  } catch (const nlohmann::json::exception&) {
    return "";
  }
}

void print_job(const v1::Job& job, const Connection& c) {
  if (c.json) {
    std::cout << to_json(job) << "\n";
    return;
  }
  std::cout << "job " << job.job_id() << " " << v1::JobState_Name(job.state());
  if (job.state() == v1::QUEUED) std::cout << " (position " << job.queue_position() << ")";
  if (job.state() == v1::RUNNING)
    std::cout << " (" << job.current_stage() << " " << static_cast<int>(job.progress() * 100)
              << "%)";
  std::cout << "\n";
  for (const auto& s : job.stages())
    std::cout << "  stage " << s.name() << ": " << s.seconds() << " s  "
              << stats_summary(s.stats_json()) << "\n";
  for (const auto& a : job.artifacts())
    std::cout << "  artifact " << a.stage() << " (" << v1::ArtifactKind_Name(a.kind()) << ", "
              << a.bytes() << " bytes)\n";
  if (!job.error_code().empty())
    std::cout << "  reason: " << job.error_code() << ": " << job.error_message()
              << (job.error_stage().empty() ? "" : " (stage " + job.error_stage() + ")") << "\n";
}

// ------------------------------------------------------------------------------ fetch

v1::ArtifactFormat format_for(const std::string& name, const fs::path& output) {
  static const std::map<std::string, v1::ArtifactFormat> kFormats = {
      {"obj", v1::FORMAT_OBJ}, {"ply", v1::FORMAT_PLY}, {"off", v1::FORMAT_OFF},
      {"vtk", v1::FORMAT_VTK}, {"stl", v1::FORMAT_STL}, {"pb", v1::FORMAT_PROTO_MESH},
      {"proto", v1::FORMAT_PROTO_MESH}, {"mha", v1::FORMAT_MHA},
      {"json", v1::FORMAT_JSON_DOCUMENT}, {"stored", v1::ARTIFACT_FORMAT_UNSPECIFIED}};
  std::string key = name;
  if (key.empty()) {
    key = output.extension().string();
    if (!key.empty()) key = key.substr(1);
    if (key.empty()) return v1::ARTIFACT_FORMAT_UNSPECIFIED;
  }
  std::transform(key.begin(), key.end(), key.begin(), ::tolower);
  const auto it = kFormats.find(key);
  if (it == kFormats.end())
    throw Exit{kBadInput, "unknown format '" + key + "' (obj, ply, off, vtk, stl, pb, mha, json)"};
  return it->second;
}

// Downloads one artifact to `output` (written as output.partial, checked, renamed).
void fetch(const Connection& c, v1::Meshing::Stub& stub, const std::string& job_id,
           const std::string& stage, v1::ArtifactFormat format, const fs::path& output) {
  grpc::ClientContext context;
  c.prepare(context, false);
  v1::GetArtifactRequest request;
  request.set_job_id(job_id);
  request.set_stage(stage);
  request.set_format(format);
  auto reader = stub.GetArtifact(&context, request);
  if (output.has_parent_path()) fs::create_directories(output.parent_path());
  const fs::path partial = output.string() + ".partial";
  std::ofstream out(partial, std::ios::binary);
  if (!out) throw Exit{kBadInput, "cannot write " + partial.string()};
  v1::ArtifactChunk chunk;
  Sha256 sha;
  int64_t bytes = 0;
  std::optional<v1::ArtifactTrailer> trailer;
  while (reader->Read(&chunk)) {
    if (chunk.has_data()) {
      out.write(chunk.data().data(), static_cast<std::streamsize>(chunk.data().size()));
      sha.update(chunk.data().data(), chunk.data().size());
      bytes += static_cast<int64_t>(chunk.data().size());
    } else if (chunk.has_trailer()) {
      trailer = chunk.trailer();
    }
  }
  const grpc::Status status = reader->Finish();
  out.close();
  if (!status.ok()) {
    fs::remove(partial);
    fail(status, c);
  }
  const std::string digest = sha.hex();
  if (!trailer || trailer->bytes() != bytes || trailer->sha256() != digest) {
    fs::remove(partial);
    throw Exit{kInternal, "download of " + output.string() + " is incomplete or corrupt"};
  }
  fs::rename(partial, output);
}

// ------------------------------------------------------------------------------ watch

// Streams events until the terminal one, reconnecting after dropped connections for up to
// `retry_s` seconds. Returns the final state.
v1::JobState watch(const Connection& c, const std::string& job_id, int64_t after, double retry_s,
                   bool quiet) {
  auto stub = c.stub();
  ProgressDisplay display(quiet || c.json);
  int64_t last = after;
  auto down_since = std::chrono::steady_clock::now();
  bool down = false;
  for (;;) {
    grpc::ClientContext context;
    c.prepare(context, false);
    context.set_wait_for_ready(down);
    if (down)
      context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(5));
    v1::WatchJobRequest request;
    request.set_job_id(job_id);
    request.set_after_sequence(last);
    auto reader = stub->WatchJob(&context, request);
    v1::JobEvent event;
    std::optional<v1::JobState> final_state;
    while (reader->Read(&event)) {
      down = false;
      if (event.sequence() > last) last = event.sequence();
      if (c.json) {
        std::cout << to_json(event) << std::endl;
      } else if (event.has_queued()) {
        display.message("queued at position " + std::to_string(event.queued().position()));
      } else if (event.has_started()) {
        display.message("started (attempt " + std::to_string(event.started().attempt()) + ")");
      } else if (event.has_stage_started()) {
        const auto& s = event.stage_started();
        display.stage_started(s.stage(), s.number(), s.count());
      } else if (event.has_progress()) {
        display.progress(event.progress().stage(), event.progress().fraction(),
                         event.progress().message());
      } else if (event.has_stage_finished()) {
        const auto& s = event.stage_finished().summary();
        display.stage_finished(s.name(), s.seconds(), stats_summary(s.stats_json()));
      } else if (event.has_artifact_ready()) {
        const auto& a = event.artifact_ready().artifact();
        display.message("artifact " + a.stage() + " ready (" + std::to_string(a.bytes()) +
                        " bytes)");
      } else if (event.has_requeued()) {
        display.message("re-queued: " + event.requeued().reason());
      } else if (event.has_finished()) {
        const auto& f = event.finished();
        std::string text = "job " + job_id + " " + v1::JobState_Name(f.state());
        if (!f.error_code().empty()) text += ": " + f.error_code() + ": " + f.error_message();
        display.message(text);
      }
      if (event.has_finished()) final_state = event.finished().state();
    }
    const grpc::Status status = reader->Finish();
    if (final_state) return *final_state;
    if (status.ok()) return v1::JOB_STATE_UNSPECIFIED;
    const bool retryable = unreachable(status) || status.error_code() == grpc::StatusCode::CANCELLED;
    if (!retryable) fail(status, c);
    if (!down) {
      down = true;
      down_since = std::chrono::steady_clock::now();
      if (!quiet && !c.json) std::cerr << "connection lost; reconnecting…\n";
    }
    if (std::chrono::steady_clock::now() - down_since > std::chrono::duration<double>(retry_s))
      fail(status, c);
    std::this_thread::sleep_for(std::chrono::milliseconds(250));
  }
}

// ----------------------------------------------------------------------------- submit

struct SubmitArgs {
  std::string input;
  std::vector<std::string> seeds, seeds_mm, sets, labels;
  std::string config, until, output, format, intermediates, idempotency_key;
  int priority = 0;
  bool watch = false;
  uint64_t phantom_seed = 1;
  double phantom_noise = 0;
  double retry_s = 60;
};

// The same seed syntax and checks as `run` (pipeline::parse_seed), as a proto seed.
v1::Seed parse_seed(const std::string& text, v1::Seed::Frame frame) {
  const auto seed = pipeline::parse_seed(text, frame == v1::Seed::VOXEL
                                                   ? pipeline::Seed::Kind::kVoxel
                                                   : pipeline::Seed::Kind::kPhysical);
  v1::Seed s;
  s.set_frame(frame);
  s.set_x(seed.value.x());
  s.set_y(seed.value.y());
  s.set_z(seed.value.z());
  return s;
}

std::pair<std::string, std::string> key_value(const std::string& kv, const char* flag) {
  const auto eq = kv.find('=');
  if (eq == std::string::npos || eq == 0)
    throw Exit{kBadInput, std::string(flag) + " '" + kv + "' is not key=value"};
  return {kv.substr(0, eq), kv.substr(eq + 1)};
}

void apply_config(v1::JobSpec& spec, const std::string& path) {
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(read_text(path));
  } catch (const nlohmann::json::exception& e) {
    throw Exit{kBadInput, path + ": " + e.what()};
  }
  if (!j.is_object()) throw Exit{kBadInput, path + ": expected a JSON object"};
  for (const auto& [key, value] : j.items()) {
    if (key == "seeds") {
      for (const auto& s : value) {
        const bool mm = s.contains("mm");
        const auto& p = mm ? s["mm"] : s["voxel"];
        if (!p.is_array() || p.size() != 3)
          throw Exit{kBadInput, path + ": seeds need {\"voxel\":[i,j,k]} or {\"mm\":[x,y,z]}"};
        v1::Seed seed;
        seed.set_frame(mm ? v1::Seed::PHYSICAL_MM : v1::Seed::VOXEL);
        seed.set_x(p[0]);
        seed.set_y(p[1]);
        seed.set_z(p[2]);
        *spec.add_seeds() = seed;
      }
    } else {
      (*spec.mutable_parameters())[key] = value.is_string() ? value.get<std::string>() : value.dump();
    }
  }
}

v1::FileEncoding encoding_for(const fs::path& path) {
  std::string name = path.filename().string();
  std::transform(name.begin(), name.end(), name.begin(), ::tolower);
  auto ends = [&](const std::string& s) {
    return name.size() >= s.size() && name.compare(name.size() - s.size(), s.size(), s) == 0;
  };
  if (ends(".nii.gz")) return v1::NIFTI_GZ;
  if (ends(".nii")) return v1::NIFTI;
  if (ends(".nrrd")) return v1::NRRD;
  if (ends(".mha")) return v1::METAIMAGE;
  if (ends(".vtk")) return v1::VTK;
  if (ends(".zip")) return v1::DICOM_ZIP;
  if (ends(".stl")) return v1::SURFACE_STL;
  if (ends(".ply")) return v1::SURFACE_PLY;
  if (ends(".obj")) return v1::SURFACE_OBJ;
  if (ends(".off")) return v1::SURFACE_OFF;
  if (ends(".vtp")) return v1::SURFACE_VTP;
  if (ends(".mhd") || ends(".nhdr"))
    throw Exit{kBadInput, path.string() + " has detached data; convert it to .mha/.nrrd first"};
  throw Exit{kBadInput, path.string() + ": unknown volume type (.nii .nii.gz .nrrd .mha .vtk, "
                                        "a DICOM folder or .zip, or phantom:NAME)"};
}

// Streams the spec and the bytes; returns the job as the server acknowledged it.
v1::Job submit(const Connection& c, v1::JobSpec spec, const std::function<bool(std::string&)>& next) {
  auto stub = c.stub();
  grpc::ClientContext context;
  c.prepare(context, false);
  v1::Job job;
  auto writer = stub->SubmitJob(&context, &job);
  v1::SubmitJobRequest request;
  *request.mutable_spec() = std::move(spec);
  bool open = writer->Write(request);
  Sha256 sha;
  std::string chunk;
  while (open && next(chunk)) {
    sha.update(chunk.data(), chunk.size());
    request.Clear();
    request.set_chunk(chunk);
    open = writer->Write(request);
  }
  if (open) {
    request.Clear();
    request.mutable_end()->set_sha256(sha.hex());
    writer->Write(request);
    writer->WritesDone();
  }
  const grpc::Status status = writer->Finish();
  if (!status.ok()) fail(status, c);
  return job;
}

void submit_command(const SubmitArgs& args, const Connection& c) {
  v1::JobSpec spec;
  if (!args.config.empty()) apply_config(spec, args.config);
  for (const auto& kv : args.sets) {
    const auto [k, v] = key_value(kv, "--set");
    (*spec.mutable_parameters())[k] = v;
  }
  if (!args.seeds.empty() || !args.seeds_mm.empty()) spec.clear_seeds();
  for (const auto& s : args.seeds) *spec.add_seeds() = parse_seed(s, v1::Seed::VOXEL);
  for (const auto& s : args.seeds_mm) *spec.add_seeds() = parse_seed(s, v1::Seed::PHYSICAL_MM);
  for (const auto& kv : args.labels) {
    const auto [k, v] = key_value(kv, "--label");
    (*spec.mutable_labels())[k] = v;
  }
  spec.set_priority(args.priority);
  spec.set_until(args.until);
  spec.set_idempotency_key(args.idempotency_key);

  std::function<bool(std::string&)> next;
  std::shared_ptr<std::string> memory;
  std::shared_ptr<std::ifstream> file;
  if (args.input.rfind("phantom:", 0) == 0) {
    phantom::Options po;
    po.preset = phantom::parse_preset(args.input.substr(8));
    po.seed = args.phantom_seed;
    po.noise_sigma = args.phantom_noise;
    const Volume volume = phantom::generate(po).volume;
    auto* raw = spec.mutable_raw();
    for (int i = 0; i < 3; ++i) {
      raw->add_dims(volume.dims[i]);
      raw->add_spacing(volume.spacing[i]);
      raw->add_origin(volume.origin[i]);
    }
    for (int i = 0; i < 9; ++i) raw->add_direction(volume.direction(i / 3, i % 3));
    raw->set_type(v1::FLOAT32);
    memory = std::make_shared<std::string>(reinterpret_cast<const char*>(volume.data.data()),
                                           volume.data.size() * sizeof(float));
  } else if (fs::is_directory(args.input)) {
    spec.set_file_encoding(v1::DICOM_ZIP);
    memory = std::make_shared<std::string>(zip_folder(args.input));
  } else {
    spec.set_file_encoding(encoding_for(args.input));
    file = std::make_shared<std::ifstream>(args.input, std::ios::binary);
    if (!*file) throw Exit{kBadInput, "cannot read " + args.input};
    spec.set_total_bytes(static_cast<int64_t>(fs::file_size(args.input)));
  }
  if (memory) {
    spec.set_total_bytes(static_cast<int64_t>(memory->size()));
    auto offset = std::make_shared<size_t>(0);
    next = [memory, offset](std::string& chunk) {
      if (*offset >= memory->size()) return false;
      chunk = memory->substr(*offset, kChunk);
      *offset += chunk.size();
      return true;
    };
  } else {
    next = [file](std::string& chunk) {
      chunk.resize(kChunk);
      file->read(chunk.data(), static_cast<std::streamsize>(chunk.size()));
      chunk.resize(static_cast<size_t>(file->gcount()));
      return !chunk.empty();
    };
  }

  const v1::Job job = submit(c, std::move(spec), next);
  if (c.json) std::cout << to_json(job) << std::endl;
  else std::cout << "job " << job.job_id() << " " << v1::JobState_Name(job.state()) << std::endl;
  if (!args.watch) return;

  const v1::JobState state = watch(c, job.job_id(), 0, args.retry_s, false);
  auto stub = c.stub();
  if (!args.intermediates.empty()) {
    grpc::ClientContext context;
    c.prepare(context);
    v1::GetJobRequest request;
    request.set_job_id(job.job_id());
    v1::Job current;
    const grpc::Status status = stub->GetJob(&context, request, &current);
    if (!status.ok()) fail(status, c);
    for (const auto& a : current.artifacts()) {
      char name[16];
      std::snprintf(name, sizeof name, "%02d-", a.number());
      const char* ext = a.kind() == v1::MESH ? ".ply" : a.kind() == v1::VOLUME ? ".mha" : ".json";
      fetch(c, *stub, job.job_id(), a.stage(), v1::ARTIFACT_FORMAT_UNSPECIFIED,
            fs::path(args.intermediates) / (name + a.stage() + ext));
    }
  }
  if (state == v1::SUCCEEDED && !args.output.empty()) {
    fetch(c, *stub, job.job_id(), "", format_for(args.format, args.output), args.output);
    if (!c.json) std::cerr << "wrote " << args.output << "\n";
  }
  if (state != v1::SUCCEEDED)
    throw Exit{exit_code_for(state), "job " + job.job_id() + " ended " + v1::JobState_Name(state)};
}

// ------------------------------------------------------------------------ simple calls

template <class Request, class Response, class Call>
Response unary(const Connection& c, const Request& request, Call call) {
  auto stub = c.stub();
  grpc::ClientContext context;
  c.prepare(context);
  Response response;
  const grpc::Status status = call(*stub, &context, request, &response);
  if (!status.ok()) fail(status, c);
  return response;
}

v1::JobState parse_state(const std::string& name) {
  std::string upper = name;
  std::transform(upper.begin(), upper.end(), upper.begin(), ::toupper);
  v1::JobState state;
  if (!v1::JobState_Parse(upper, &state) || state == v1::JOB_STATE_UNSPECIFIED)
    throw Exit{kBadInput, "unknown state '" + name +
                              "' (QUEUED, RUNNING, SUCCEEDED, FAILED, CANCELLED)"};
  return state;
}

// grpc.health.v1.Health/Check through the generic stub, so the client needs no copy of
// health.proto: the request is HealthCheckRequest{service = 1: string}, the answer
// HealthCheckResponse{status = 1: enum}, encoded here by hand (tag 0x0a: field 1, length-
// delimited; tag 0x08: field 1, varint). Returns the status name (SERVING = 1, NOT_SERVING = 2,
// SERVICE_UNKNOWN = 3, UNKNOWN = 0).
std::string health_check(const Connection& conn, const std::string& service) {
  std::string request;
  if (!service.empty()) {
    if (service.size() > 127) throw Exit{kBadInput, "service name longer than 127 bytes"};
    request = std::string{'\x0a', char(service.size())} + service;
  }
  grpc::Slice slice(request);
  grpc::ByteBuffer request_buffer(&slice, 1);
  grpc::ByteBuffer response_buffer;
  grpc::ClientContext context;
  conn.prepare(context);
  grpc::GenericStub stub(conn.channel());
  std::promise<grpc::Status> done;
  stub.UnaryCall(&context, "/grpc.health.v1.Health/Check", grpc::StubOptions(), &request_buffer,
                 &response_buffer, [&done](grpc::Status status) { done.set_value(status); });
  const grpc::Status status = done.get_future().get();
  if (!status.ok()) {
    const int code = status.error_code() == grpc::StatusCode::UNAVAILABLE ||
                             status.error_code() == grpc::StatusCode::DEADLINE_EXCEEDED
                         ? kUnreachable
                         : kBadInput;
    throw Exit{code, "health check of " + conn.server + ": " + status.error_message()};
  }
  std::vector<grpc::Slice> slices;
  if (!response_buffer.Dump(&slices).ok()) throw Exit{kInternal, "unreadable health answer"};
  std::string bytes;
  for (const auto& s : slices) bytes.append(reinterpret_cast<const char*>(s.begin()), s.size());
  int value = 0;  // proto3: a missing field is UNKNOWN (0)
  if (bytes.size() >= 2 && bytes[0] == '\x08') value = static_cast<unsigned char>(bytes[1]);
  switch (value) {
    case 1: return "SERVING";
    case 2: return "NOT_SERVING";
    case 3: return "SERVICE_UNKNOWN";
    default: return "UNKNOWN";
  }
}

}  // namespace

void add_remote_commands(CLI::App& app) {
  auto conn = std::make_shared<Connection>();

  auto sargs = std::make_shared<SubmitArgs>();
  auto* submit_cmd = app.add_subcommand("submit", "Upload a volume to the server and queue a job");
  submit_cmd->add_option("input", sargs->input,
                         "Volume file (.nii .nii.gz .nrrd .mha .vtk), DICOM folder or .zip, a "
                         "surface (.stl .ply .obj .off .vtp), or phantom:NAME")
      ->required();
  submit_cmd->add_option("--seed", sargs->seeds, "Seed voxel i,j,k (repeatable)");
  submit_cmd->add_option("--seed-mm", sargs->seeds_mm, "Seed point x,y,z in mm (repeatable)");
  submit_cmd->add_option("--set", sargs->sets, "Pipeline parameter key=value (repeatable)");
  submit_cmd->add_option("--config", sargs->config, "JSON file with pipeline parameters");
  submit_cmd->add_option("--priority", sargs->priority, "0..9, higher runs first")
      ->capture_default_str();
  submit_cmd->add_option("--label", sargs->labels, "Label key=value (repeatable)");
  submit_cmd->add_option("--idempotency-key", sargs->idempotency_key,
                         "Resubmitting with this key returns the same job");
  submit_cmd->add_option("--until", sargs->until, "Last stage to run");
  submit_cmd->add_flag("--watch", sargs->watch, "Watch the job to its end");
  submit_cmd->add_option("-o,--output", sargs->output, "With --watch: write the final mesh here");
  submit_cmd->add_option("--format", sargs->format, "Mesh format for -o; default from extension");
  submit_cmd->add_option("--intermediates", sargs->intermediates,
                         "With --watch: download every stage artifact as DIR/NN-stage.ext");
  submit_cmd->add_option("--phantom-seed", sargs->phantom_seed, "Random seed for phantom: inputs");
  submit_cmd->add_option("--phantom-noise", sargs->phantom_noise, "Noise for phantom: inputs");
  submit_cmd->add_option("--retry", sargs->retry_s, "Seconds to keep reconnecting a lost watch");
  add_connection_options(submit_cmd, *conn);
  submit_cmd->callback([sargs, conn] { submit_command(*sargs, *conn); });

  auto job_id = std::make_shared<std::string>();
  auto after = std::make_shared<int64_t>(0);
  auto retry = std::make_shared<double>(60);
  auto* watch_cmd = app.add_subcommand("watch", "Stream a job's events until it ends");
  watch_cmd->add_option("job", *job_id, "Job id")->required();
  watch_cmd->add_option("--after", *after, "Resume after this event sequence number");
  watch_cmd->add_option("--retry", *retry, "Seconds to keep reconnecting a lost connection")
      ->capture_default_str();
  add_connection_options(watch_cmd, *conn);
  watch_cmd->callback([conn, job_id, after, retry] {
    const v1::JobState state = watch(*conn, *job_id, *after, *retry, false);
    if (state == v1::FAILED || state == v1::CANCELLED)
      throw Exit{exit_code_for(state), "job " + *job_id + " ended " + v1::JobState_Name(state)};
  });

  auto* status_cmd = app.add_subcommand("status", "Show one job");
  status_cmd->add_option("job", *job_id, "Job id")->required();
  add_connection_options(status_cmd, *conn);
  status_cmd->callback([conn, job_id] {
    v1::GetJobRequest request;
    request.set_job_id(*job_id);
    print_job(unary<v1::GetJobRequest, v1::Job>(*conn, request,
                                                [](auto& s, auto* ctx, const auto& r, auto* out) {
                                                  return s.GetJob(ctx, r, out);
                                                }),
              *conn);
  });

  auto states = std::make_shared<std::vector<std::string>>();
  auto labels = std::make_shared<std::vector<std::string>>();
  auto page_size = std::make_shared<int>(100);
  auto page_token = std::make_shared<std::string>();
  auto* list_cmd = app.add_subcommand("list", "List your jobs, newest first");
  list_cmd->add_option("--state", *states, "Only jobs in these states (repeatable)");
  list_cmd->add_option("--label", *labels, "Only jobs with this label key=value (repeatable)");
  list_cmd->add_option("--page-size", *page_size, "Jobs per page, 1..1000")->capture_default_str();
  list_cmd->add_option("--page-token", *page_token, "Continue from a previous page");
  add_connection_options(list_cmd, *conn);
  list_cmd->callback([conn, states, labels, page_size, page_token] {
    v1::ListJobsRequest request;
    for (const auto& s : *states) request.add_states(parse_state(s));
    for (const auto& kv : *labels) {
      const auto [k, v] = key_value(kv, "--label");
      (*request.mutable_labels())[k] = v;
    }
    request.set_page_size(*page_size);
    request.set_page_token(*page_token);
    const auto response = unary<v1::ListJobsRequest, v1::ListJobsResponse>(
        *conn, request,
        [](auto& s, auto* ctx, const auto& r, auto* out) { return s.ListJobs(ctx, r, out); });
    if (conn->json) {
      std::cout << to_json(response) << "\n";
      return;
    }
    for (const auto& job : response.jobs()) {
      std::cout << job.job_id() << "  " << v1::JobState_Name(job.state());
      for (const auto& [k, v] : job.labels()) std::cout << "  " << k << "=" << v;
      std::cout << "\n";
    }
    if (!response.next_page_token().empty())
      std::cout << "more: --page-token " << response.next_page_token() << "\n";
  });

  auto* cancel_cmd = app.add_subcommand("cancel", "Cancel a queued or running job");
  cancel_cmd->add_option("job", *job_id, "Job id")->required();
  add_connection_options(cancel_cmd, *conn);
  cancel_cmd->callback([conn, job_id] {
    v1::CancelJobRequest request;
    request.set_job_id(*job_id);
    print_job(unary<v1::CancelJobRequest, v1::Job>(*conn, request,
                                                   [](auto& s, auto* ctx, const auto& r, auto* out) {
                                                     return s.CancelJob(ctx, r, out);
                                                   }),
              *conn);
  });

  auto* delete_cmd = app.add_subcommand("delete", "Delete a finished job with its data");
  delete_cmd->add_option("job", *job_id, "Job id")->required();
  add_connection_options(delete_cmd, *conn);
  delete_cmd->callback([conn, job_id] {
    v1::DeleteJobRequest request;
    request.set_job_id(*job_id);
    unary<v1::DeleteJobRequest, v1::DeleteJobResponse>(
        *conn, request,
        [](auto& s, auto* ctx, const auto& r, auto* out) { return s.DeleteJob(ctx, r, out); });
    if (conn->json) std::cout << "{\"job_id\":\"" << *job_id << "\",\"deleted\":true}\n";
    else std::cout << "deleted " << *job_id << "\n";
  });

  auto service = std::make_shared<std::string>();
  auto* health_cmd = app.add_subcommand(
      "health", "Ask the server's grpc.health.v1 service; exit 0 only when SERVING (a probe for "
                "container health checks and load balancers)");
  health_cmd->add_option("--service", *service,
                         "Service to ask about; default the whole server (\"\")");
  add_connection_options(health_cmd, *conn);
  health_cmd->callback([conn, service] {
    const std::string status = health_check(*conn, *service);
    if (conn->json) {
      std::cout << nlohmann::json{{"server", conn->server}, {"status", status}}.dump() << "\n";
    } else {
      std::cout << status << "\n";
    }
    if (status != "SERVING") throw Exit{kUnreachable, conn->server + " is " + status};
  });

  auto stage = std::make_shared<std::string>();
  auto format = std::make_shared<std::string>();
  auto output = std::make_shared<std::string>();
  auto* fetch_cmd = app.add_subcommand("fetch", "Download a job's final mesh or a stage artifact");
  fetch_cmd->add_option("job", *job_id, "Job id")->required();
  fetch_cmd->add_option("--stage", *stage, "Stage whose artifact to fetch; default the final mesh");
  fetch_cmd->add_option("--format", *format,
                        "obj, ply, off, vtk, stl, pb (proto mesh), mha, json, stored; default "
                        "from the -o extension");
  fetch_cmd->add_option("-o,--output", *output, "Output file")->required();
  add_connection_options(fetch_cmd, *conn);
  fetch_cmd->callback([conn, job_id, stage, format, output] {
    auto stub = conn->stub();
    fetch(*conn, *stub, *job_id, *stage, format_for(*format, *output), *output);
    if (conn->json) std::cout << "{\"job_id\":\"" << *job_id << "\",\"output\":\"" << *output << "\"}\n";
    else std::cout << "wrote " << *output << "\n";
  });
}

}  // namespace angiomesh::cli
