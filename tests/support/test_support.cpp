#include "support/test_support.h"

#include "angiomesh/volume/io.h"

#include <array>
#include <cstdio>
#include <cstdlib>
#include <random>
#include <sys/wait.h>

namespace angiomesh::testing {

TempDir::TempDir() {
  std::random_device rd;
  const auto base = std::filesystem::temp_directory_path();
  for (int attempt = 0; attempt < 100; ++attempt) {
    auto candidate = base / ("angiomesh-test-" + std::to_string(rd()));
    if (std::filesystem::create_directory(candidate)) {
      path_ = candidate;
      return;
    }
  }
  throw std::runtime_error("could not create a temporary folder");
}

TempDir::~TempDir() {
  std::error_code ec;
  std::filesystem::remove_all(path_, ec);
}

std::optional<std::filesystem::path> shared_data() {
  std::filesystem::path dir = ANGIOMESH_SHARED_DATA;
  if (const char* env = std::getenv("ANGIOMESH_SHARED_DATA")) dir = env;
  if (std::filesystem::is_directory(dir)) return dir;
  return std::nullopt;
}

std::filesystem::path bin_dir() { return ANGIOMESH_BIN_DIR; }

std::filesystem::path source_dir() { return ANGIOMESH_SOURCE_DIR; }

phantom::Phantom normalized_phantom(phantom::Preset preset, double noise) {
  phantom::Options o;
  o.preset = preset;
  o.noise_sigma = noise;
  auto p = phantom::generate(o);
  volume::normalize(p.volume);
  return p;
}

CommandResult run_command(const std::string& command_line) {
  CommandResult result;
  FILE* pipe = popen((command_line + " 2>&1").c_str(), "r");
  if (!pipe) return result;
  std::array<char, 4096> buffer{};
  size_t n = 0;
  while ((n = fread(buffer.data(), 1, buffer.size(), pipe)) > 0) result.output.append(buffer.data(), n);
  const int status = pclose(pipe);
  result.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return result;
}

}  // namespace angiomesh::testing
