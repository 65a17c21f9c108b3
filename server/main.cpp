// angiomesh-server: the meshing service over a durable SQLite job store (DESIGN §2).
#include "job_queue.h"
#include "service.h"
#include "store.h"

#include "angiomesh/util/allocator.h"
#include "angiomesh/util/error.h"

#include <CLI/CLI.hpp>
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>
#include <nlohmann/json.hpp>
#include <spdlog/pattern_formatter.h>
#include <spdlog/sinks/stdout_sinks.h>
#include <spdlog/spdlog.h>

#include <csignal>
#include <fstream>
#include <iostream>
#include <thread>

namespace {

namespace fs = std::filesystem;
using namespace angiomesh;

// One JSON object per line: {"time","level","msg"}.
class JsonFormatter final : public spdlog::formatter {
 public:
  void format(const spdlog::details::log_msg& msg, spdlog::memory_buf_t& dest) override {
    const auto ms = std::chrono::duration_cast<std::chrono::milliseconds>(
                        msg.time.time_since_epoch()).count();
    nlohmann::json line = {{"time_unix_ms", ms},
                           {"level", spdlog::level::to_string_view(msg.level).data()},
                           {"msg", std::string(msg.payload.data(), msg.payload.size())}};
    const std::string text = line.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace) + "\n";
    dest.append(text.data(), text.data() + text.size());
  }
  std::unique_ptr<spdlog::formatter> clone() const override {
    return std::make_unique<JsonFormatter>();
  }
};

std::string read_file(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw InvalidInput("server", "cannot read " + path);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

bool is_loopback(const std::string& listen) {
  const auto colon = listen.rfind(':');
  std::string host = colon == std::string::npos ? listen : listen.substr(0, colon);
  if (host.size() > 2 && host.front() == '[') host = host.substr(1, host.size() - 2);
  return host == "localhost" || host == "::1" || host.rfind("127.", 0) == 0;
}

struct Flags {
  std::string listen = "127.0.0.1:50051";
  std::string data_dir = "angiomesh-data";
  int workers = 2;
  int job_threads = 0;
  int64_t max_upload_bytes = int64_t{2} << 30;
  int64_t max_voxels = int64_t{1} << 28;
  int max_queue = 1000;
  int max_running = 0;
  double job_timeout = 3600;
  int subscriber_buffer = 64;
  double drain_timeout = 10;
  bool fail_interrupted = false;
  std::string tls_cert, tls_key, tls_client_ca, tokens;
  bool insecure = false;
  std::string log_format = "text";
  std::string log_level = "info";
  std::string port_file;
};

}  // namespace

int main(int argc, char** argv) {
  angiomesh::tune_allocator();  // first, before any thread starts
  CLI::App app{"angiomesh-server: the angiomesh meshing service (gRPC, durable job queue)"};
  Flags f;
  app.set_config("--config", "", "Config file (TOML/INI: key = value, same names as the flags)");
  app.add_option("--listen", f.listen, "HOST:PORT to listen on (port 0 picks a free one)")
      ->capture_default_str();
  app.add_option("--data-dir", f.data_dir, "Folder of the job store (jobs.db) and blobs")
      ->capture_default_str();
  app.add_option("--workers", f.workers, "Job worker threads (jobs run at once)")
      ->check(CLI::Range(1, 256))->capture_default_str();
  app.add_option("--job-threads", f.job_threads, "Default threads per job; 0 = all cores")
      ->check(CLI::Range(0, 256))->capture_default_str();
  app.add_option("--max-upload-bytes", f.max_upload_bytes, "Largest upload, bytes")
      ->check(CLI::PositiveNumber)->capture_default_str();
  app.add_option("--max-voxels", f.max_voxels, "Largest volume, voxels")
      ->check(CLI::PositiveNumber)->capture_default_str();
  app.add_option("--max-queue", f.max_queue, "QUEUED jobs before submit is refused")
      ->check(CLI::Range(1, 1000000))->capture_default_str();
  app.add_option("--max-running", f.max_running, "Jobs running at once; 0 = --workers")
      ->check(CLI::Range(0, 256))->capture_default_str();
  app.add_option("--job-timeout", f.job_timeout, "Wall-time limit per job run, seconds")
      ->check(CLI::PositiveNumber)->capture_default_str();
  app.add_option("--watch-buffer", f.subscriber_buffer,
                 "Events buffered per watcher; a slower watcher is caught up from the store")
      ->check(CLI::Range(1, 100000))->capture_default_str();
  app.add_option("--drain-timeout", f.drain_timeout,
                 "On SIGTERM, seconds to wait for running jobs to be re-queued")
      ->check(CLI::NonNegativeNumber)->capture_default_str();
  app.add_flag("--fail-interrupted", f.fail_interrupted,
               "On start, mark jobs interrupted by a crash FAILED instead of re-queuing them");
  app.add_option("--tls-cert", f.tls_cert, "PEM certificate chain of the server");
  app.add_option("--tls-key", f.tls_key, "PEM private key of the server");
  app.add_option("--tls-client-ca", f.tls_client_ca,
                 "PEM CA bundle: require and verify client certificates (mutual TLS)");
  app.add_option("--tokens", f.tokens, "Token file: '<tenant> <token>' per line");
  app.add_flag("--insecure", f.insecure,
               "Allow a non-loopback listen address without TLS or tokens");
  app.add_option("--log-format", f.log_format, "text or json (one object per line)")
      ->check(CLI::IsMember({"text", "json"}))->capture_default_str();
  app.add_option("--log-level", f.log_level, "trace, debug, info, warn, error")
      ->check(CLI::IsMember({"trace", "debug", "info", "warn", "error"}))->capture_default_str();
  app.add_option("--port-file", f.port_file, "Write the port actually bound to this file");
  CLI11_PARSE(app, argc, argv);

  auto logger = spdlog::stderr_logger_mt("angiomesh-server");
  if (f.log_format == "json") logger->set_formatter(std::make_unique<JsonFormatter>());
  logger->set_level(spdlog::level::from_str(f.log_level));
  logger->flush_on(spdlog::level::info);
  spdlog::set_default_logger(logger);

  // Signals are taken by one thread with sigwait; every other thread blocks them.
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGTERM);
  sigaddset(&signals, SIGINT);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);

  try {
    const bool tls = !f.tls_cert.empty() || !f.tls_key.empty();
    if (tls && (f.tls_cert.empty() || f.tls_key.empty()))
      throw InvalidInput("server", "--tls-cert and --tls-key go together");
    if (!f.tls_client_ca.empty() && !tls)
      throw InvalidInput("server", "--tls-client-ca needs --tls-cert and --tls-key");
    if (!is_loopback(f.listen) && !tls && f.tokens.empty() && !f.insecure)
      throw InvalidInput("server", "refusing to listen on non-loopback " + f.listen +
                                       " without TLS or tokens; pass --insecure to allow it");

    server::ServiceOptions service_options;
    service_options.max_upload_bytes = f.max_upload_bytes;
    service_options.max_voxels = f.max_voxels;
    if (!f.tokens.empty()) service_options.tokens = server::read_tokens(f.tokens);

    fs::create_directories(f.data_dir);
    auto store = server::open_sqlite_store(fs::path(f.data_dir) / "jobs.db");
    server::QueueOptions queue_options;
    queue_options.data_dir = f.data_dir;
    queue_options.workers = f.workers;
    queue_options.max_running = f.max_running > 0 ? f.max_running : f.workers;
    queue_options.max_queued = f.max_queue;
    queue_options.job_timeout_s = f.job_timeout;
    queue_options.subscriber_buffer = f.subscriber_buffer;
    queue_options.fail_interrupted = f.fail_interrupted;
    queue_options.max_voxels = f.max_voxels;
    queue_options.job_threads = f.job_threads;
    server::JobQueue queue(*store, queue_options);
    queue.start();
    auto service = server::make_meshing_service(queue, service_options);

    std::shared_ptr<grpc::ServerCredentials> credentials = grpc::InsecureServerCredentials();
    if (tls) {
      grpc::SslServerCredentialsOptions ssl(
          f.tls_client_ca.empty() ? GRPC_SSL_DONT_REQUEST_CLIENT_CERTIFICATE
                                  : GRPC_SSL_REQUEST_AND_REQUIRE_CLIENT_CERTIFICATE_AND_VERIFY);
      ssl.pem_key_cert_pairs.push_back({read_file(f.tls_key), read_file(f.tls_cert)});
      if (!f.tls_client_ca.empty()) ssl.pem_root_certs = read_file(f.tls_client_ca);
      credentials = grpc::SslServerCredentials(ssl);
    }
    grpc::EnableDefaultHealthCheckService(true);
    grpc::reflection::InitProtoReflectionServerBuilderPlugin();
    grpc::ServerBuilder builder;
    int port = 0;
    builder.AddListeningPort(f.listen, credentials, &port);
    builder.RegisterService(service.get());
    builder.SetMaxReceiveMessageSize(4 << 20);
    std::unique_ptr<grpc::Server> rpc_server = builder.BuildAndStart();
    if (!rpc_server || port == 0) throw InvalidInput("server", "cannot listen on " + f.listen);
    // The whole server ("") and the meshing service by name; SetServingStatus(bool) later
    // flips both.
    rpc_server->GetHealthCheckService()->SetServingStatus("angiomesh.v1.Meshing", true);
    rpc_server->GetHealthCheckService()->SetServingStatus(true);
    spdlog::info("angiomesh-server listening on {} (port {}, {}, {}), data in {}", f.listen, port,
                 tls ? (f.tls_client_ca.empty() ? "TLS" : "mutual TLS") : "plaintext",
                 service_options.tokens.empty() ? "no tokens" : "bearer tokens", f.data_dir);
    if (!f.port_file.empty()) {
      const fs::path partial = f.port_file + ".partial";
      std::ofstream(partial) << port << "\n";
      fs::rename(partial, f.port_file);
    }

    int signal_number = 0;
    sigwait(&signals, &signal_number);
    spdlog::info("signal {}: draining (health NOT_SERVING, re-queuing running jobs)",
                 signal_number);
    rpc_server->GetHealthCheckService()->SetServingStatus(false);
    const auto drain = std::chrono::milliseconds(static_cast<int64_t>(f.drain_timeout * 1000));
    std::thread shutdown([&] {
      rpc_server->Shutdown(std::chrono::system_clock::now() + drain);
    });
    const bool drained = queue.stop(drain);
    shutdown.join();
    spdlog::info("stopped ({})", drained ? "all jobs re-queued" : "drain deadline passed");
    spdlog::shutdown();
    if (!drained) std::_Exit(0);  // workers still inside a stage; restart re-queues their jobs
    return 0;
  } catch (const angiomesh::Error& e) {
    spdlog::error("{}", e.what());
    std::cerr << "angiomesh-server: " << e.message() << "\n";
    return e.code() == ErrorCode::kInternal ? 1 : 2;
  } catch (const std::exception& e) {
    spdlog::error("{}", e.what());
    std::cerr << "angiomesh-server: " << e.what() << "\n";
    return 1;
  }
}
