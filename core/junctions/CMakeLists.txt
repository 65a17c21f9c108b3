# Stage 7: junction quad meshes by Mixed-Integer Quadrangulation (Bommes et al. 2009), one file
# per step of the chain: cross_field.cpp (boundary-aligned 4-RoSy field), cut_graph.cpp (cut to a
# disk through the singularities), parametrisation.cpp (seamless integer-grid map, greedy rounding),
# quad_extraction.cpp (QEx-style tracing of the integer iso-lines), junction_mesher.cpp (the chain
# in one call, with the validity checks).
angiomesh_module(junctions
  SOURCES cross_field.cpp cut_graph.cpp parametrisation.cpp quad_extraction.cpp junction_mesher.cpp
  DEPS angiomesh::mesh angiomesh::util
  PRIVATE_DEPS Eigen3::Eigen spdlog::spdlog nlohmann_json::nlohmann_json)
