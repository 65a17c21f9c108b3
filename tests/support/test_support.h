#pragma once
// Helpers shared by the test suites: temporary folders, the shared data folder, running binaries.
#include "angiomesh/phantom/phantom.h"

#include <filesystem>
#include <optional>
#include <string>

namespace angiomesh::testing {

// A fresh empty folder under the system temp dir, removed on destruction.
class TempDir {
 public:
  TempDir();
  ~TempDir();
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  const std::filesystem::path& path() const { return path_; }
  std::filesystem::path operator/(const std::string& name) const { return path_ / name; }

 private:
  std::filesystem::path path_;
};

// ../shared/data (or $ANGIOMESH_SHARED_DATA) when it exists, else nullopt.
std::optional<std::filesystem::path> shared_data();
// The folder with the project's executables (<build>/bin).
std::filesystem::path bin_dir();
// The repository's root folder (for scripts/ and proto/).
std::filesystem::path source_dir();

// A phantom whose volume is normalised to [0,1] as stage 1 does (percentile window).
phantom::Phantom normalized_phantom(phantom::Preset preset, double noise = 0);

struct CommandResult {
  int exit_code = -1;
  std::string output;  // stdout and stderr together
};
// Runs a shell command line and captures its output.
CommandResult run_command(const std::string& command_line);

}  // namespace angiomesh::testing

// Skips the current test with a clear message when ../shared/data is absent.
#define ANGIOMESH_REQUIRE_SHARED_DATA(var)                                                    \
  const auto var##_opt = ::angiomesh::testing::shared_data();                                 \
  if (!var##_opt) GTEST_SKIP() << "../shared/data is absent (a user's clone has none)";       \
  const std::filesystem::path var = *var##_opt
