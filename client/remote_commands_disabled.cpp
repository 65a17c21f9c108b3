// Built when ANGIOMESH_BUILD_SERVER is OFF: the remote commands exist but say why they cannot run.
#include "commands.h"

namespace angiomesh::cli {

void add_remote_commands(CLI::App& app) {
  for (const char* name : {"submit", "watch", "status", "list", "cancel", "delete", "fetch",
                           "health"}) {
    app.add_subcommand(name, "Remote command (this build has no gRPC support)")
        ->allow_extras()
        ->callback([] {
          throw Exit{kInternal, "this angiomesh was built with ANGIOMESH_BUILD_SERVER=OFF"};
        });
  }
}

}  // namespace angiomesh::cli
