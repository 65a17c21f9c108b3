angiomesh_module(util
  SOURCES error.cpp progress.cpp
  DEPS Eigen3::Eigen spdlog::spdlog nlohmann_json::nlohmann_json Threads::Threads)

# Only the entry points (angiomesh, angiomesh-server, angiomesh-bench) link it: it brings tcmalloc
# in as the process's malloc (and tests/allocator_test, which checks it). The libraries and the
# other tests stay on glibc's.
angiomesh_module(allocator
  SOURCES allocator.cpp
  DEPS gperftools::tcmalloc_minimal)
