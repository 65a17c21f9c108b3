# Stage 7: junction quad meshes by Mixed-Integer Quadrangulation (Bommes et al. 2009), one file
# per step of the chain: cross_field.cpp (boundary-aligned 4-RoSy field), cut_graph.cpp (cut to a
# disk through the singularities), parametrisation.cpp (seamless integer-grid map, greedy rounding),
# quad_extraction.cpp (QEx-style tracing of the integer iso-lines), junction_mesher.cpp (the chain
# in one call, with the validity checks), and recombine.cpp (the quad fallback: coarse triangles
# paired and split; the only file here with CGAL headers).
angiomesh_module(junctions
  SOURCES cross_field.cpp cut_graph.cpp parametrisation.cpp quad_extraction.cpp junction_mesher.cpp
          recombine.cpp
  DEPS angiomesh::mesh angiomesh::util
  PRIVATE_DEPS CGAL::CGAL Eigen3::Eigen TBB::tbb spdlog::spdlog nlohmann_json::nlohmann_json)
# The same CGAL configuration as core/conditioning, which instantiates the same remeshing templates:
# with different macros the two copies of one template differ and the linker keeps one of them
# (an ODR violation: it crashed in CGAL's Kd_tree destructor).
set_source_files_properties(recombine.cpp PROPERTIES
  COMPILE_DEFINITIONS "CGAL_EIGEN3_ENABLED;CGAL_LINKED_WITH_TBB")

# A developer's tool, not built by default: meshes the junction patches of a segmented mesh (the
# pipeline's --intermediates 06-segmentation.ply) one by one and prints what the mesher did.
add_executable(junction_probe EXCLUDE_FROM_ALL junction_probe.cpp)
target_link_libraries(junction_probe PRIVATE angiomesh::junctions angiomesh::mesh spdlog::spdlog)
angiomesh_target(junction_probe)
