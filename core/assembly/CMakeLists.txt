angiomesh_module(assembly
  SOURCES assembly.cpp
  DEPS angiomesh::mesh angiomesh::util
  PRIVATE_DEPS spdlog::spdlog nlohmann_json::nlohmann_json)
