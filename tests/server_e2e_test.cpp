// End-to-end tests of the service: a real angiomesh-server process on a free loopback port with a
// temporary data dir, driven by the real `angiomesh` client (and, for malformed upload streams,
// by scripts/python_client.py when Debian's python3-grpcio is installed).
#include "support/test_support.h"

#include "angiomesh/mesh/io.h"
#include "angiomesh/mesh/report.h"
#include "angiomesh/phantom/phantom.h"
#include "angiomesh/pipeline/pipeline.h"
#include "angiomesh/volume/dicom_writer.h"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <chrono>
#include <cmath>
#include <csignal>
#include <fstream>
#include <spawn.h>
#include <sstream>
#include <sys/wait.h>
#include <thread>

extern char** environ;

namespace {

namespace fs = std::filesystem;
using angiomesh::testing::bin_dir;
using angiomesh::testing::run_command;
using angiomesh::testing::TempDir;
using nlohmann::json;
using Clock = std::chrono::steady_clock;

std::string quote(const std::string& s) { return "'" + s + "'"; }

// A server process; stopped with SIGKILL on destruction unless stopped before.
class Server {
 public:
  Server(fs::path data_dir, std::vector<std::string> extra = {})
      : data_dir_(std::move(data_dir)), extra_(std::move(extra)) {
    start();
  }
  ~Server() {
    if (pid_ > 0) kill9();
  }

  void start() {
    const fs::path port_file = data_dir_.string() + ".port";
    fs::remove(port_file);
    std::vector<std::string> args = {(bin_dir() / "angiomesh-server").string(),
                                     "--listen", "127.0.0.1:0", "--data-dir", data_dir_.string(),
                                     "--port-file", port_file.string(), "--log-level", "warn"};
    args.insert(args.end(), extra_.begin(), extra_.end());
    std::vector<char*> argv;
    for (auto& a : args) argv.push_back(a.data());
    argv.push_back(nullptr);
    ASSERT_EQ(posix_spawn(&pid_, argv[0], nullptr, nullptr, argv.data(), environ), 0)
        << "cannot start " << args[0];
    const auto deadline = Clock::now() + std::chrono::seconds(30);
    while (!fs::exists(port_file)) {
      int status = 0;
      ASSERT_EQ(waitpid(pid_, &status, WNOHANG), 0) << "angiomesh-server exited at start";
      ASSERT_LT(Clock::now(), deadline) << "angiomesh-server did not start within 30 s";
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    std::ifstream(port_file) >> port_;
  }

  void kill9() {
    ::kill(pid_, SIGKILL);
    waitpid(pid_, nullptr, 0);
    pid_ = -1;
  }

  // SIGTERM; returns the seconds until the process exited (or -1 after 30 s) and its exit code.
  std::pair<double, int> terminate() {
    const auto t0 = Clock::now();
    ::kill(pid_, SIGTERM);
    int status = 0;
    while (waitpid(pid_, &status, WNOHANG) == 0) {
      if (Clock::now() - t0 > std::chrono::seconds(30)) {
        kill9();
        return {-1, -1};
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    pid_ = -1;
    return {std::chrono::duration<double>(Clock::now() - t0).count(),
            WIFEXITED(status) ? WEXITSTATUS(status) : -1};
  }

  std::string address() const { return "127.0.0.1:" + std::to_string(port_); }

  // Runs the client with --server appended.
  angiomesh::testing::CommandResult client(const std::string& args,
                                           const std::string& conn = "") const {
    return run_command((bin_dir() / "angiomesh").string() + " " + args + " --server " +
                       address() + " " + conn);
  }

 private:
  fs::path data_dir_;
  std::vector<std::string> extra_;
  pid_t pid_ = -1;
  int port_ = 0;
};

// The first JSON object line of a client's output.
json first_json(const std::string& output) {
  std::istringstream in(output);
  std::string line;
  while (std::getline(in, line))
    if (!line.empty() && line.front() == '{') return json::parse(line);
  return json();
}

std::vector<json> json_lines(const std::string& output) {
  std::vector<json> out;
  std::istringstream in(output);
  std::string line;
  while (std::getline(in, line))
    if (!line.empty() && line.front() == '{') out.push_back(json::parse(line));
  return out;
}

std::string submit_id(const Server& server, const std::string& args,
                      const std::string& conn = "") {
  const auto r = server.client("submit " + args + " --json", conn);
  EXPECT_EQ(r.exit_code, 0) << r.output;
  return first_json(r.output).value("job_id", "");
}

json status(const Server& server, const std::string& id, const std::string& conn = "") {
  const auto r = server.client("status " + id + " --json", conn);
  EXPECT_EQ(r.exit_code, 0) << r.output;
  return first_json(r.output);
}

std::string wait_state(const Server& server, const std::string& id,
                       const std::vector<std::string>& states, double seconds = 60) {
  const auto deadline = Clock::now() + std::chrono::duration<double>(seconds);
  std::string state;
  while (Clock::now() < deadline) {
    state = status(server, id).value("state", "");
    if (std::find(states.begin(), states.end(), state) != states.end()) return state;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  return state;
}

bool python_grpc_available() {
  return run_command("/usr/bin/python3 -c 'import grpc, grpc_tools'").exit_code == 0;
}

std::string python_client() {
  return "/usr/bin/python3 " +
         (angiomesh::testing::source_dir() / "scripts" / "python_client.py").string();
}

// A job that keeps a worker busy for a while: the largest phantom.
constexpr const char* kSlowInput = "phantom:paper-scale";

TEST(ServerE2E, SubmitWatchFetchGivesTheMeshOfALocalRun) {
  TempDir tmp;
  Server server(tmp / "data");
  const auto local = run_command((bin_dir() / "angiomesh").string() + " run phantom:tree -q -o " +
                                 quote((tmp / "local.ply").string()) + " --intermediates " +
                                 quote((tmp / "local").string()));
  ASSERT_EQ(local.exit_code, 0) << local.output;

  const auto submitted = server.client("submit phantom:tree --json");
  ASSERT_EQ(submitted.exit_code, 0) << submitted.output;
  const json job = first_json(submitted.output);
  ASSERT_TRUE(job.contains("job_id")) << submitted.output;
  EXPECT_EQ(job.value("state", ""), "QUEUED") << "submit --json reports the state as in the proto";
  const std::string id = job["job_id"];

  const auto watched = server.client("watch " + id + " --json");
  ASSERT_EQ(watched.exit_code, 0) << watched.output;
  std::vector<std::string> started, finished;
  std::string terminal;
  for (const json& e : json_lines(watched.output)) {
    if (e.contains("stage_started")) started.push_back(e["stage_started"]["stage"]);
    if (e.contains("stage_finished")) finished.push_back(e["stage_finished"]["summary"]["name"]);
    if (e.contains("finished")) terminal = e["finished"]["state"];
  }
  EXPECT_EQ(started, angiomesh::pipeline::stage_names()) << "a stage_started event per stage, in order";
  EXPECT_EQ(finished, angiomesh::pipeline::stage_names()) << "a stage_finished event per stage";
  EXPECT_EQ(terminal, "SUCCEEDED");

  // The pipeline is bit-reproducible across processes and thread counts (the skeleton's
  // contraction runs in an address-ordered arena, docs/conditioning-skeleton.md): the served
  // stage artifacts and the final mesh are those of `angiomesh run`.
  const auto fetched_stage = server.client("fetch " + id + " --stage isosurface -o " +
                                           quote((tmp / "remote-isosurface.ply").string()));
  ASSERT_EQ(fetched_stage.exit_code, 0) << fetched_stage.output;
  const auto c = angiomesh::mesh::read(tmp / "local" / "03-isosurface.ply");
  const auto d = angiomesh::mesh::read(tmp / "remote-isosurface.ply");
  ASSERT_GT(c.face_count(), 0u);
  EXPECT_EQ(c.points, d.points) << "the served stage artifact has the vertices of `angiomesh run`";
  EXPECT_EQ(c.faces, d.faces) << "the served stage artifact has the faces of `angiomesh run`";
  const auto fetched = server.client("fetch " + id + " -o " + quote((tmp / "remote.ply").string()));
  ASSERT_EQ(fetched.exit_code, 0) << fetched.output;
  const auto a = angiomesh::mesh::read(tmp / "local.ply");
  const auto b = angiomesh::mesh::read(tmp / "remote.ply");
  ASSERT_GT(a.face_count(), 0u);
  for (const auto* m : {&a, &b}) {
    const auto rep = angiomesh::mesh::report(*m, nullptr, {false});
    EXPECT_TRUE(rep.closed && rep.manifold && rep.oriented);
    EXPECT_EQ(rep.genus, 0);
    EXPECT_EQ(m->face_ints.count("segment"), 1u) << "the served mesh keeps its face labels";
    EXPECT_EQ(m->face_ints.count("kind"), 1u);
  }
  EXPECT_EQ(a.points, b.points) << "the served mesh has the vertices of `angiomesh run`";
  EXPECT_EQ(a.faces, b.faces) << "the served mesh has the faces of `angiomesh run`";
  EXPECT_EQ(a.face_ints, b.face_ints) << "and the same per-face segment and kind";

  // Every format converts; a watch resumed after the last event sends nothing.
  for (const char* ext : {"obj", "off", "vtk", "stl", "pb"}) {
    const fs::path out = tmp / (std::string("remote.") + ext);
    const auto r = server.client("fetch " + id + " -o " + quote(out.string()));
    EXPECT_EQ(r.exit_code, 0) << ext << ": " << r.output;
    EXPECT_GT(fs::file_size(out), 0u) << ext;
  }
  // The skeleton serves as a VTK polyline with radii.
  const fs::path skeleton_vtk = tmp / "skeleton.vtk";
  const auto sk = server.client("fetch " + id + " --stage skeleton -o " + quote(skeleton_vtk.string()));
  ASSERT_EQ(sk.exit_code, 0) << sk.output;
  std::ifstream vtk_in(skeleton_vtk);
  const std::string vtk((std::istreambuf_iterator<char>(vtk_in)), std::istreambuf_iterator<char>());
  EXPECT_EQ(vtk.rfind("# vtk DataFile", 0), 0u);
  EXPECT_NE(vtk.find("\nLINES "), std::string::npos);
  EXPECT_NE(vtk.find("SCALARS radius double"), std::string::npos);
  // proto3 JSON prints int64 fields as strings.
  const int64_t last = std::stoll(status(server, id).value("last_sequence", std::string("0")));
  const auto resumed = server.client("watch " + id + " --json --after " + std::to_string(last));
  EXPECT_EQ(resumed.exit_code, 0) << resumed.output;
  EXPECT_TRUE(json_lines(resumed.output).empty()) << "resuming after the last event sends none";
}

TEST(ServerE2E, SubmitWithWatchWritesTheMeshAndIntermediatesInOneCommand) {
  TempDir tmp;
  Server server(tmp / "data");
  const auto r = server.client("submit phantom:tree --watch -o " + quote((tmp / "m.obj").string()) +
                               " --intermediates " + quote((tmp / "inter").string()));
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_GT(angiomesh::mesh::read(tmp / "m.obj").face_count(), 0u);
  int files = 0;
  for (const auto& e : fs::directory_iterator(tmp / "inter")) files += e.is_regular_file();
  EXPECT_GE(files, 1) << "an artifact file per finished stage";
}

TEST(ServerE2E, CancelStopsTheRunningStageWithinASecond) {
  TempDir tmp;
  Server server(tmp / "data", {"--workers", "1"});
  const std::string id = submit_id(server, kSlowInput);
  ASSERT_EQ(wait_state(server, id, {"RUNNING", "SUCCEEDED", "FAILED"}), "RUNNING");
  // Cancel inside a running stage (the level set), not while the previous stage's artifact is
  // being written to disk.
  for (int n = 0; n < 400 && status(server, id).value("current_stage", "") != "levelset"; ++n)
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  const auto now_ms = [] {
    return std::chrono::duration_cast<std::chrono::milliseconds>(
               std::chrono::system_clock::now().time_since_epoch())
        .count();
  };
  // What starting a client process costs on this machine right now (not part of the server's
  // cancellation latency): the same binary, doing nothing.
  const auto spawn_start = now_ms();
  run_command((angiomesh::testing::bin_dir() / "angiomesh").string() + " --version");
  const auto spawn_ms = now_ms() - spawn_start;
  const auto requested_ms = now_ms() + spawn_ms;
  const auto c = server.client("cancel " + id);
  ASSERT_EQ(c.exit_code, 0) << c.output;
  const std::string state = wait_state(server, id, {"CANCELLED", "SUCCEEDED", "FAILED"}, 10);
  if (state == "SUCCEEDED") GTEST_SKIP() << "the job finished before the cancel arrived";
  EXPECT_EQ(state, "CANCELLED");
  const auto w = server.client("watch " + id + " --json");
  EXPECT_EQ(w.exit_code, 5) << "watch of a cancelled job exits 5: " << w.output;
  int64_t finished_ms = 0;
  for (const json& e : json_lines(w.output))
    if (e.contains("finished")) finished_ms = std::stoll(e.value("unix_ms", std::string("0")));
  // From the cancel request (client start + its start-up cost) to the server's terminal event.
  EXPECT_LT(finished_ms - requested_ms, 1000) << "cancel reaches the running stage within 1 s";
}

TEST(ServerE2E, FullQueueRefusesWithResourceExhausted) {
  TempDir tmp;
  Server server(tmp / "data", {"--workers", "1", "--max-queue", "1"});
  const std::string running = submit_id(server, kSlowInput);
  ASSERT_EQ(wait_state(server, running, {"RUNNING"}), "RUNNING");
  submit_id(server, "phantom:tree");  // fills the queue
  const auto r = server.client("submit phantom:tree");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("RESOURCE_EXHAUSTED"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("queue is full"), std::string::npos) << r.output;
}

TEST(ServerE2E, UploadsOverTheLimitsAreRefusedPrecisely) {
  TempDir tmp;
  Server server(tmp / "data", {"--max-upload-bytes", "1000", "--max-voxels", "1000000"});
  auto r = server.client("submit phantom:tree");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("RESOURCE_EXHAUSTED"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("upload limit of 1000 bytes"), std::string::npos) << r.output;

  std::ofstream(tmp / "fake.nii") << "this is not a NIfTI header, just text of some length";
  r = server.client("submit " + quote((tmp / "fake.nii").string()));
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("INVALID_ARGUMENT"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("NIfTI"), std::string::npos) << r.output;

  const auto list = server.client("list --json");
  EXPECT_EQ(first_json(list.output).value("jobs", json::array()).size(), 0u)
      << "refused uploads leave no job behind";
}

TEST(ServerE2E, MalformedUploadStreamsAreRefusedByThePythonClient) {
  if (!python_grpc_available()) GTEST_SKIP() << "/usr/bin/python3 lacks grpcio/grpc_tools";
  TempDir tmp;
  Server server(tmp / "data");
  const std::string base = python_client() + " --server " + server.address() + " bad-upload ";
  const std::vector<std::pair<std::string, std::string>> cases = {
      {"truncated", "INVALID_ARGUMENT"},     {"checksum", "INVALID_ARGUMENT"},
      {"header-mismatch", "INVALID_ARGUMENT"}, {"unknown-encoding", "INVALID_ARGUMENT"},
      {"too-many-voxels", "RESOURCE_EXHAUSTED"}, {"oversized-chunk", "INVALID_ARGUMENT"}};
  for (const auto& [kind, code] : cases) {
    const auto r = run_command(base + kind);
    EXPECT_EQ(r.exit_code, 0) << kind << ": " << r.output;
    EXPECT_NE(r.output.find(code), std::string::npos) << kind << ": " << r.output;
  }
  const auto list = server.client("list --json");
  EXPECT_EQ(first_json(list.output).value("jobs", json::array()).size(), 0u);
  const auto ok = run_command(python_client() + " --server " + server.address() + " demo -o " +
                              quote((tmp / "py.obj").string()));
  EXPECT_EQ(ok.exit_code, 0) << ok.output;
  EXPECT_GT(angiomesh::mesh::read(tmp / "py.obj").face_count(), 0u);
}

TEST(ServerE2E, SlowWatchersNeitherBlockTheJobNorLoseEvents) {
  if (!python_grpc_available()) GTEST_SKIP() << "/usr/bin/python3 lacks grpcio/grpc_tools";
  TempDir tmp;
  // Four events per watcher at most: a watcher that does not read overflows its buffer at once
  // and is caught up from the store when it reads again.
  Server server(tmp / "data", {"--watch-buffer", "4"});
  const std::string id = submit_id(server, "phantom:tree");
  ASSERT_FALSE(id.empty());
  std::string watchers;
  for (int i = 0; i < 4; ++i)
    watchers += python_client() + " --server " + server.address() + " slow-watch " + id +
                " --delay 8 > " + quote((tmp / ("w" + std::to_string(i) + ".json")).string()) +
                " 2>&1 & ";
  run_command("sh -c \"" + watchers + "wait\" > /dev/null 2>&1 &");
  // The job runs to its end while nobody reads.
  EXPECT_EQ(wait_state(server, id, {"SUCCEEDED", "FAILED", "CANCELLED"}, 7), "SUCCEEDED");
  for (int i = 0; i < 4; ++i) {
    const fs::path out = tmp / ("w" + std::to_string(i) + ".json");
    json summary;
    for (int wait = 0; wait < 300 && summary.is_null(); ++wait) {
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
      std::ifstream in(out);
      std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
      summary = first_json(text);
    }
    ASSERT_FALSE(summary.is_null()) << "watcher " << i << " did not finish";
    EXPECT_EQ(summary["terminal"], "SUCCEEDED") << summary.dump();
    EXPECT_EQ(summary["increasing"], true) << summary.dump();
    EXPECT_EQ(summary["stages_finished"].get<std::vector<std::string>>(),
              angiomesh::pipeline::stage_names())
        << "every stage_finished event reaches a slow watcher: " << summary.dump();
    EXPECT_GT(summary["events"].get<int>(), 4) << "more events than the buffer holds";
  }
}

TEST(ServerE2E, IdempotentResubmitReturnsTheSameJob) {
  TempDir tmp;
  Server server(tmp / "data");
  const std::string a = submit_id(server, "phantom:tree --idempotency-key k1 --label study=7");
  const std::string b = submit_id(server, "phantom:tree --idempotency-key k1 --label study=7");
  EXPECT_FALSE(a.empty());
  EXPECT_EQ(a, b) << "same key, same content: same job";
  const auto r = server.client("submit phantom:tree --idempotency-key k1 --set smoothing_iterations=5");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("INVALID_ARGUMENT"), std::string::npos) << r.output;
  const auto list = server.client("list --json --label study=7");
  EXPECT_EQ(first_json(list.output)["jobs"].size(), 1u);
}

TEST(ServerE2E, TenantsSeeOnlyTheirOwnJobs) {
  TempDir tmp;
  std::ofstream(tmp / "tokens") << "# tenant token\nalice alice-token-0123456789\n"
                                   "bob bob-token-0123456789abc\n";
  Server server(tmp / "data", {"--tokens", (tmp / "tokens").string()});
  const std::string alice = "--token alice-token-0123456789";
  const std::string bob = "--token bob-token-0123456789abc";
  const std::string id = submit_id(server, "phantom:tree", alice);
  ASSERT_FALSE(id.empty());
  EXPECT_EQ(status(server, id, alice).value("job_id", ""), id);

  auto r = server.client("status " + id, bob);
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("PERMISSION_DENIED"), std::string::npos) << r.output;
  r = server.client("list --json", bob);
  EXPECT_EQ(first_json(r.output).value("jobs", json::array()).size(), 0u) << r.output;
  r = server.client("cancel " + id, bob);
  EXPECT_NE(r.output.find("PERMISSION_DENIED"), std::string::npos) << r.output;
  r = server.client("status " + id);
  EXPECT_NE(r.output.find("UNAUTHENTICATED"), std::string::npos) << r.output;
  r = server.client("status " + id, "--token wrong-token-000000000000");
  EXPECT_NE(r.output.find("UNAUTHENTICATED"), std::string::npos) << r.output;
}

TEST(ServerE2E, TlsAndMutualTlsAcceptOnlyVerifiedPeers) {
  if (run_command("openssl version").exit_code != 0) GTEST_SKIP() << "no openssl tool";
  TempDir tmp;
  const std::string d = tmp.path().string();
  const std::string req = "openssl req -x509 -newkey rsa:2048 -nodes -days 1 -subj ";
  ASSERT_EQ(run_command(req + "/CN=localhost -addext subjectAltName=DNS:localhost,IP:127.0.0.1 "
                              "-keyout " + d + "/server.key -out " + d + "/server.crt").exit_code, 0);
  ASSERT_EQ(run_command(req + "/CN=client -keyout " + d + "/client.key -out " + d + "/client.crt")
                .exit_code, 0);
  {
    Server server(tmp / "tls", {"--tls-cert", d + "/server.crt", "--tls-key", d + "/server.key"});
    auto r = server.client("list --json", "--tls-ca " + d + "/server.crt");
    EXPECT_EQ(r.exit_code, 0) << "TLS with the server's CA works: " << r.output;
    r = server.client("list --timeout 3");
    EXPECT_EQ(r.exit_code, 3) << "plaintext to a TLS server is unreachable: " << r.output;
  }
  Server server(tmp / "mtls", {"--tls-cert", d + "/server.crt", "--tls-key", d + "/server.key",
                               "--tls-client-ca", d + "/client.crt"});
  auto r = server.client("list --json --timeout 3", "--tls-ca " + d + "/server.crt");
  EXPECT_NE(r.exit_code, 0) << "mutual TLS refuses a client without a certificate: " << r.output;
  r = server.client("list --json", "--tls-ca " + d + "/server.crt --tls-cert " + d +
                                       "/client.crt --tls-key " + d + "/client.key");
  EXPECT_EQ(r.exit_code, 0) << "mutual TLS with the client's certificate works: " << r.output;
}

TEST(ServerE2E, RefusesNonLoopbackWithoutTlsOrTokens) {
  TempDir tmp;
  const auto r = run_command((bin_dir() / "angiomesh-server").string() +
                             " --listen 0.0.0.0:0 --data-dir " + quote((tmp / "d").string()));
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("--insecure"), std::string::npos) << r.output;
}

TEST(ServerE2E, KillNineAndRestartKeepsFinishedJobsAndRequeuesInterruptedOnes) {
  TempDir tmp;
  const fs::path data = tmp / "data";
  std::string done, cancelled, running, queued;
  {
    Server server(data, {"--workers", "1"});
    done = submit_id(server, "phantom:tree");
    ASSERT_EQ(wait_state(server, done, {"SUCCEEDED", "FAILED"}), "SUCCEEDED");
    running = submit_id(server, kSlowInput);
    queued = submit_id(server, "phantom:tree --priority 0");
    cancelled = submit_id(server, "phantom:tree");
    server.client("cancel " + cancelled);
    ASSERT_EQ(wait_state(server, running, {"RUNNING"}), "RUNNING");
    server.kill9();
  }
  Server server(data, {"--workers", "1"});
  const json d = status(server, done);
  EXPECT_EQ(d.value("state", ""), "SUCCEEDED");
  EXPECT_EQ(status(server, cancelled).value("state", ""), "CANCELLED");
  const std::string r = status(server, running).value("state", "");
  EXPECT_NE(r, "FAILED");
  EXPECT_TRUE(r == "QUEUED" || r == "RUNNING" || r == "SUCCEEDED") << r;
  EXPECT_GE(status(server, running).value("attempts", 0), 1);
  EXPECT_NE(status(server, queued).value("state", ""), "FAILED");
  // The finished artifacts are intact: the download matches the stored checksum.
  const auto fetched = server.client("fetch " + done + " --format stored -o " +
                                     quote((tmp / "after.ply").string()));
  ASSERT_EQ(fetched.exit_code, 0) << fetched.output;
  ASSERT_FALSE(d["artifacts"].empty());
  // Nothing half-written survives the restart. The re-queued job may already be running again
  // and writing its own new partial files (its work.partial folder), so its folder is left out.
  int partials = 0;
  for (const auto& e : fs::recursive_directory_iterator(data))
    partials += e.path().filename().string().find(".partial") != std::string::npos &&
                e.path().string().find(running) == std::string::npos;
  EXPECT_EQ(partials, 0) << "no partial files after restart";
  EXPECT_EQ(wait_state(server, running, {"SUCCEEDED", "FAILED", "CANCELLED"}, 120), "SUCCEEDED")
      << "the re-queued job runs to the end";
}

TEST(ServerE2E, FailInterruptedMarksCrashedJobsFailed) {
  TempDir tmp;
  const fs::path data = tmp / "data";
  std::string running;
  {
    Server server(data, {"--workers", "1"});
    running = submit_id(server, kSlowInput);
    ASSERT_EQ(wait_state(server, running, {"RUNNING"}), "RUNNING");
    server.kill9();
  }
  Server server(data, {"--workers", "1", "--fail-interrupted"});
  const json s = status(server, running);
  EXPECT_EQ(s.value("state", ""), "FAILED");
  EXPECT_EQ(s.value("error_code", ""), "INTERRUPTED");
}

TEST(ServerE2E, SigtermRequeuesTheRunningJobAndExits) {
  TempDir tmp;
  const fs::path data = tmp / "data";
  std::string id;
  {
    Server server(data, {"--workers", "1", "--drain-timeout", "5"});
    id = submit_id(server, kSlowInput);
    ASSERT_EQ(wait_state(server, id, {"RUNNING"}), "RUNNING");
    const auto [seconds, code] = server.terminate();
    EXPECT_GE(seconds, 0) << "the server exits after SIGTERM";
    EXPECT_LT(seconds, 6) << "within the drain deadline";
    EXPECT_EQ(code, 0);
  }
  Server server(data, {"--workers", "1"});
  const json s = status(server, id);
  EXPECT_NE(s.value("state", ""), "FAILED");
  const auto w = server.client("watch " + id + " --json");
  bool requeued = false;
  for (const json& e : json_lines(w.output)) requeued |= e.contains("requeued");
  EXPECT_TRUE(requeued) << "the event log records the re-queue: " << w.output.substr(0, 2000);
  EXPECT_EQ(w.exit_code, 0) << "after the restart the job runs to SUCCEEDED";
}

TEST(ServerE2E, DeleteRemovesTheJobAndItsBlobs) {
  TempDir tmp;
  Server server(tmp / "data");
  const std::string id = submit_id(server, "phantom:tree");
  ASSERT_EQ(wait_state(server, id, {"SUCCEEDED", "FAILED"}), "SUCCEEDED");
  ASSERT_TRUE(fs::exists(tmp / "data" / "blobs" / id));
  const auto r = server.client("delete " + id);
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_FALSE(fs::exists(tmp / "data" / "blobs" / id)) << "the upload and artifacts are gone";
  EXPECT_EQ(server.client("status " + id).exit_code, 2);
}

TEST(ServerE2E, AJobOverTheWallTimeLimitFailsWithDeadlineExceeded) {
  TempDir tmp;
  Server server(tmp / "data", {"--job-timeout", "1"});
  const std::string id = submit_id(server, kSlowInput);
  ASSERT_FALSE(id.empty());
  EXPECT_EQ(wait_state(server, id, {"FAILED", "SUCCEEDED", "CANCELLED"}, 60), "FAILED");
  const json job = status(server, id);
  EXPECT_EQ(job.value("error_code", ""), "DEADLINE_EXCEEDED") << job.dump();
  EXPECT_NE(job.value("error_message", "").find("limit of 1"), std::string::npos) << job.dump();
}

TEST(ServerE2E, ADicomFolderUploadsAsAZipAndMeshes) {
  TempDir tmp;
  Server server(tmp / "data");
  // The tree phantom as a DICOM series of int16 slices.
  angiomesh::phantom::Options po;
  po.preset = angiomesh::phantom::Preset::kTree;
  angiomesh::Volume v = angiomesh::phantom::generate(po).volume;
  for (float& x : v.data) x = std::floor(1000 * x);
  angiomesh::volume::write_dicom_series(v, tmp / "series");
  const auto r = server.client("submit " + quote((tmp / "series").string()) +
                               " --until isosurface --watch -o " + quote((tmp / "m.ply").string()));
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const auto m = angiomesh::mesh::read(tmp / "m.ply");
  const auto rep = angiomesh::mesh::report(m, nullptr, {false});
  EXPECT_GT(m.face_count(), 1000u);
  EXPECT_TRUE(rep.closed && rep.manifold);
  EXPECT_EQ(rep.genus, 0);
}

// `angiomesh health` is the container's and load balancers' probe: the standard
// grpc.health.v1 service answers without a bearer token, for the server and the meshing service.
TEST(ServerE2E, HealthAnswersServingWithoutAToken) {
  TempDir tmp;
  const fs::path tokens = tmp / "tokens.txt";
  std::ofstream(tokens) << "alice alice-token-0123456789\n";
  Server server(tmp / "data", {"--tokens", tokens.string()});
  auto r = server.client("health");
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("SERVING"), std::string::npos) << r.output;
  r = server.client("health --service angiomesh.v1.Meshing --json");
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_EQ(first_json(r.output).value("status", ""), "SERVING") << r.output;
  r = server.client("health --service no.such.Service");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("unknown"), std::string::npos) << r.output;
  r = run_command((bin_dir() / "angiomesh").string() + " health --server 127.0.0.1:1 --timeout 2");
  EXPECT_EQ(r.exit_code, 3) << r.output;
}

TEST(ServerE2E, UnreachableServerExitsThree) {
  const auto r = run_command((bin_dir() / "angiomesh").string() +
                             " list --server 127.0.0.1:1 --timeout 2");
  EXPECT_EQ(r.exit_code, 3) << r.output;
}

}  // namespace
