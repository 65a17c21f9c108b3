angiomesh_module(util
  SOURCES allocator.cpp error.cpp progress.cpp
  DEPS Eigen3::Eigen spdlog::spdlog nlohmann_json::nlohmann_json Threads::Threads)
