angiomesh_module(pipeline
  SOURCES params.cpp pipeline.cpp
  DEPS angiomesh::volume angiomesh::levelset angiomesh::isosurface angiomesh::mesh
       angiomesh::conditioning angiomesh::skeleton angiomesh::segmentation
       angiomesh::tubes angiomesh::junctions angiomesh::assembly
  PRIVATE_DEPS TBB::tbb)
