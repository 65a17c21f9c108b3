#pragma once
// Stage 2: fast-marching level set with topology control (paper §2.1).
//
// Voxels are free, front or conquered. From the seeds (η = 0) the front voxel with the smallest
// arrival time is conquered and its neighbours y updated by
//     η(y) = min{η(y), η(x) + max(cost(x,y), cost_min) · ‖y − x‖},
//     cost(x,y) = (1 − f(y))² + ∇f(y) · (y − x)/‖y − x‖            (paper §2.1),
// with f the normalised intensity, ‖y − x‖ the physical step (mm, anisotropic spacing) and ∇f in
// units of intensity per mean voxel size. Ties are broken by voxel index, so the result is
// deterministic and independent of the thread count (the march is sequential).
//
// Topology control. Instead of tagging cut edges on the cube grid (Bischoff & Kobbelt), we march on
// the Freudenthal (Kuhn) triangulation of the voxel grid: every voxel has 14 neighbours, the
// conquered set spans a full simplicial subcomplex K, and a voxel is conquered only if that keeps K
// contractible — its conquered link neighbours form one connected piece and the others form one
// connected piece (a lookup table over the 2^14 link configurations). A voxel that would make the
// front touch itself is *blocked*: it stays outside and the isosurface later passes through the
// edges from conquered voxels to it at `cut_fraction`, so two fronts that meet stay separated by
// a membrane 2·(1 − cut_fraction) voxels thin — never fused into a handle, never eroded by whole
// voxels. A blocked voxel is retried whenever one of its neighbours is conquered. Fronts from
// different seeds may merge (that joins components, it does not make handles). Hence K is a
// disjoint union of contractible complexes and stage 3 (marching tetrahedra on the same
// triangulation) yields spheres by construction.
//
// Throws InvalidInput (bad seeds, no vessel found), Cancelled.
#include "angiomesh/util/progress.h"
#include "angiomesh/volume/volume.h"

#include <Eigen/Core>
#include <cstdint>
#include <optional>
#include <vector>

namespace angiomesh::levelset {

struct Options {
  std::optional<double> level;    // arrival time t of the surface; nullopt: automatic (see run)
  double cost_min = 1e-3;         // lower clamp of cost(x,y) (the gradient term can make it <= 0)
  double cut_fraction = 0.85;     // where the surface crosses an edge into a blocked voxel, (0.5,1)
  double iso_intensity = 0.5;     // normalised intensity used to place vertices at sub-voxel accuracy
  double max_conquered_fraction = 0.5;  // hard stop: at most this fraction of the voxels
  double seed_min_intensity = 0.3;      // a seed voxel below this normalised intensity is background
  bool close_notches = false;           // close blocked voxels walled in by bright voxels (see run)
};

enum class VoxelState : uint8_t { kFree = 0, kFront = 1, kConquered = 2, kBlocked = 3 };

struct Result {
  std::vector<float> arrival;        // η per voxel (volume layout); +inf where never reached
  std::vector<uint8_t> inside;       // 1 for voxels of the object (conquered with η <= level)
  double level = 0;                  // the t used
  bool level_automatic = false;
  std::vector<Eigen::Vector3i> seeds;  // the seed voxels used
  int64_t conquered = 0;             // voxels inside
  int64_t blocked = 0;               // voxels refused by topology control with η <= level
  int64_t cut_edges = 0;             // edges from inside voxels to those blocked voxels
  int64_t notches_closed = 0;        // blocked voxels added after the march (close_notches)
  int64_t notch_voxels = 0;          // bright voxels added around them
  int64_t merges = 0;                // fronts of different seeds joined
  int64_t popped = 0;                // heap pops (work measure)
  int64_t components = 0;            // connected components of the object (one per unmerged seed)
  double seconds = 0;
};

// The 14 neighbour offsets of the Freudenthal triangulation, (i,j,k).
const std::vector<Eigen::Vector3i>& neighbour_offsets();

// Voxel seeds from user seeds: validated (inside the volume away from its one-voxel border, not
// background). Physical seeds are rounded to the nearest voxel. Throws InvalidInput naming the seed.
std::vector<Eigen::Vector3i> validate_seeds(const Volume& normalized,
                                            const std::vector<Eigen::Vector3d>& voxel_coordinates,
                                            const Options& options = {});

// Automatic seed: the largest 6-connected component of voxels with f >= iso_intensity (away from
// the one-voxel border) is taken as
// the main vessel tree; the seed is its voxel with the largest 3×3×3 intensity sum (ties: lowest
// index). Throws InvalidInput("no vessel found") when no voxel reaches iso_intensity.
Eigen::Vector3i automatic_seed(const Volume& normalized, const Options& options = {},
                               const StageContext& context = {});

// Notches (Options::close_notches, off by default here; the pipeline turns it on, its parameter
// close_notches). Where the front met itself inside a vessel
// (noise leaves a few bright voxels late, and the front wraps around them) topology control
// blocks a bright voxel and the isosurface gets a slit there: two sheets 2·(1 − cut_fraction)
// voxels apart, a fin the later stages must follow (vtk-carotid-pcmra: MIQ failed on the patch
// holding it at every edge length). With close_notches, after the march each bright blocked
// voxel next to the object is tried: the bright voxels of its 3×3×3 cube that are simple
// additions go in, smallest η first, until the blocked voxel itself is simple, then it goes in;
// where it never becomes simple, nothing changes. Every change is a simple addition, so the
// object stays contractible; dark voxels never go in, so the gap between two touching vessels
// (dark) is kept. The added voxels get η = t.
//
// Runs the march. `normalized` holds intensities in [0,1]. With options.level unset the level is
// chosen on the growth curve: the march records, in conquest order, how many bright (f >= iso)
// and dark voxels are conquered, and t is the arrival time that minimises dark-conquered plus
// bright-left-out; the march stops once that sum has risen well past its minimum (the front is
// leaking into background), or at max_conquered_fraction.
Result run(const Volume& normalized, const std::vector<Eigen::Vector3i>& seeds,
           const Options& options = {}, const StageContext& context = {});

// η clipped to `clip` (unreached voxels too): the stage artifact, enough to re-contour any level
// <= clip. Volume-sized; allocated on transparent huge pages where the system offers them (a
// volume-sized array faulted in 4 KiB pages costs more than the march on a virtual machine).
std::vector<float> clipped_arrival(const Result& result, double clip);

}  // namespace angiomesh::levelset
