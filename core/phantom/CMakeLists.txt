# Procedural vessel phantoms with analytic ground truth (DESIGN §4). Private: field.* (phi and its
# sampling), presets.* (the centre-line graphs).
angiomesh_module(phantom
  SOURCES phantom.cpp field.cpp presets.cpp
  DEPS angiomesh::util TBB::tbb)
