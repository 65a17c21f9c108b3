# CGAL headers stay inside report_cgal.cpp (exact intersection tests, distances); the readers are ours
# (OpenMesh's cannot hold non-manifold input) and need only zlib for compressed VTP.
angiomesh_module(mesh
  SOURCES closed_mesh.cpp conform.cpp io.cpp io_ply.cpp io_vtk.cpp io_vtp.cpp report.cpp report_cgal.cpp triangle_tree.cpp
  DEPS angiomesh::util OpenMeshCore
  PRIVATE_DEPS CGAL::CGAL ZLIB::ZLIB TBB::tbb)
