# CGAL headers stay inside skeleton_mcf.cpp (contraction); skeleton.cpp holds the tree rules,
# radii and artifacts. The contraction solves sparse systems with Eigen (CGAL_EIGEN3_ENABLED).
angiomesh_module(skeleton
  SOURCES skeleton.cpp skeleton_mcf.cpp
  DEPS angiomesh::mesh angiomesh::util
  PRIVATE_DEPS CGAL::CGAL Eigen3::Eigen spdlog::spdlog nlohmann_json::nlohmann_json)
target_compile_definitions(angiomesh_skeleton PRIVATE CGAL_EIGEN3_ENABLED)
