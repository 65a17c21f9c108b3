# CGAL headers stay inside conditioning.cpp (remeshing, hole filling, self-intersections).
# CGAL_EIGEN3_ENABLED: the hole fairing solves a sparse system with Eigen. CGAL_LINKED_WITH_TBB:
# the self-intersection test runs in parallel.
angiomesh_module(conditioning
  SOURCES conditioning.cpp
  DEPS angiomesh::mesh angiomesh::util
  PRIVATE_DEPS CGAL::CGAL Eigen3::Eigen TBB::tbb spdlog::spdlog nlohmann_json::nlohmann_json)
target_compile_definitions(angiomesh_conditioning PRIVATE CGAL_EIGEN3_ENABLED CGAL_LINKED_WITH_TBB)
