# Stage 8: tube meshes. harmonic.cpp holds the Laplacian and its sparse Cholesky solve,
# bresenham.cpp the rasterisation helpers, tubes.cpp the rings, their connection and rotation.
angiomesh_module(tubes
  SOURCES tubes.cpp harmonic.cpp bresenham.cpp
  DEPS angiomesh::mesh angiomesh::util
  PRIVATE_DEPS Eigen3::Eigen TBB::tbb spdlog::spdlog nlohmann_json::nlohmann_json)
