# Stage 7: junction quad meshes by Mixed-Integer Quadrangulation (Bommes et al. 2009), one file
# per step of the chain: cross_field.cpp (boundary-aligned 4-RoSy field), cut_graph.cpp (cut to a
# disk through the singularities), parametrisation.cpp (seamless integer-grid map, greedy rounding),
# quad_extraction.cpp (QEx-style tracing of the integer iso-lines), junction_mesher.cpp (the chain
# in one call, with the validity checks).
angiomesh_module(junctions
  SOURCES cross_field.cpp cut_graph.cpp parametrisation.cpp quad_extraction.cpp junction_mesher.cpp
  DEPS angiomesh::mesh angiomesh::util
  PRIVATE_DEPS Eigen3::Eigen spdlog::spdlog nlohmann_json::nlohmann_json)

# A developer's tool, not built by default: meshes the junction patches of a segmented mesh (the
# pipeline's --intermediates 06-segmentation.ply) one by one and prints what the mesher did.
add_executable(junction_probe EXCLUDE_FROM_ALL junction_probe.cpp)
target_link_libraries(junction_probe PRIVATE angiomesh::junctions angiomesh::mesh)
angiomesh_target(junction_probe)
