# ITK headers stay inside io.cpp (they dominate compile time).
angiomesh_module(volume
  SOURCES io.cpp
  DEPS angiomesh::util
  PRIVATE_DEPS ${ITK_LIBRARIES} ZLIB::ZLIB)
target_include_directories(angiomesh_volume SYSTEM PRIVATE ${ITK_INCLUDE_DIRS})
