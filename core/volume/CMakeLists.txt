# ITK headers stay inside itk_io.cpp (they dominate compile time, and their bundled Eigen 3.3
# cannot meet the system Eigen 3.4 in one translation unit); the pre-flight, raw decoding and
# normalisation need none.
angiomesh_module(volume
  SOURCES io.cpp itk_io.cpp preflight.cpp raw.cpp normalize.cpp
  DEPS angiomesh::util
  PRIVATE_DEPS ${ITK_LIBRARIES} ZLIB::ZLIB)
target_include_directories(angiomesh_volume SYSTEM PRIVATE ${ITK_INCLUDE_DIRS})
