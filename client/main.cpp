// angiomesh: the command-line tool. Local commands (phantom, inspect, check, run) work without a
// server; remote commands talk to angiomesh-server over gRPC.
#include "commands.h"

#include "angiomesh/util/allocator.h"
#include "angiomesh/util/error.h"

#include <spdlog/spdlog.h>
#include <iostream>

namespace {

int exit_code_for(const angiomesh::Error& e) {
  using angiomesh::ErrorCode;
  switch (e.code()) {
    case ErrorCode::kInvalidInput:
    case ErrorCode::kNotFound:
    case ErrorCode::kResourceExhausted: return angiomesh::cli::kBadInput;
    case ErrorCode::kCancelled: return angiomesh::cli::kJobCancelled;
    default: return angiomesh::cli::kInternal;
  }
}

}  // namespace

int main(int argc, char** argv) {
  angiomesh::tune_allocator();  // first, before any thread starts
  CLI::App app{"angiomesh: quad-dominant surface meshes of vessel trees from angiograms"};
  app.require_subcommand(1);
  app.set_version_flag("--version", "angiomesh 0.1.0");
  int verbose = 0;
  app.add_flag("-v,--verbose", verbose,
               "Log debug messages to stderr (-vv: trace messages too, e.g. each repair step)");
  app.parse_complete_callback([&] {
    spdlog::set_level(verbose >= 2   ? spdlog::level::trace
                      : verbose == 1 ? spdlog::level::debug
                                     : spdlog::level::warn);
  });

  angiomesh::cli::add_volume_commands(app);
  angiomesh::cli::add_phantom_command(app);
  angiomesh::cli::add_mesh_commands(app);
  angiomesh::cli::add_run_command(app);
  angiomesh::cli::add_remote_commands(app);

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    const int code = app.exit(e);
    return code == 0 ? 0 : angiomesh::cli::kBadInput;
  } catch (const angiomesh::cli::Exit& e) {
    if (!e.message.empty()) std::cerr << "angiomesh: " << e.message << "\n";
    return e.code;
  } catch (const angiomesh::Error& e) {
    std::cerr << "angiomesh: " << to_string(e.code()) << ": " << e.what() << "\n";
    return exit_code_for(e);
  } catch (const std::exception& e) {
    std::cerr << "angiomesh: internal error: " << e.what() << "\n";
    return angiomesh::cli::kInternal;
  }
  return 0;
}
