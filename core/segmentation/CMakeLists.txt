# plan.cpp is Algorithm 1 on the skeleton alone; segmentation.cpp cuts the mesh along the loops.
angiomesh_module(segmentation
  SOURCES plan.cpp segmentation.cpp
  DEPS angiomesh::mesh angiomesh::skeleton angiomesh::util
  PRIVATE_DEPS Eigen3::Eigen spdlog::spdlog nlohmann_json::nlohmann_json)
