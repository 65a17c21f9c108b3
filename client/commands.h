#pragma once
// The `angiomesh` command line: each add_* registers a group of subcommands. A subcommand's
// callback does its work and throws on failure; main() maps exceptions to exit codes in one place.
#include <CLI/CLI.hpp>

namespace angiomesh::cli {

// Exit codes of every subcommand.
enum ExitCode : int {
  kOk = 0,
  kInternal = 1,     // a bug or a dependency failure
  kBadInput = 2,     // the input file, flags or parameters are wrong
  kUnreachable = 3,  // the server could not be reached
  kJobFailed = 4,    // the remote job ended FAILED
  kJobCancelled = 5, // the remote job ended CANCELLED
};

// Thrown by a subcommand to end with a given exit code and message.
struct Exit {
  int code;
  std::string message;
};

void add_volume_commands(CLI::App& app);  // inspect                   (volume_commands.cpp)
void add_phantom_command(CLI::App& app);  // phantom                   (phantom_command.cpp)
void add_mesh_commands(CLI::App& app);    // check                     (mesh_commands.cpp)
void add_run_command(CLI::App& app);      // run                       (run_command.cpp)
void add_remote_commands(CLI::App& app);  // submit, watch, status, list, cancel, delete, fetch

}  // namespace angiomesh::cli
