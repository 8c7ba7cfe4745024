// The CGAL 3D Alpha Wrapping peer of the evaluation: wraps a point cloud with
// CGAL::alpha_wrap_3 at a setting derived from the cloud's own spacing, writes the wrap and
// prints one JSON line with the setting, the face count and the seconds it took.
//
//   alpha_wrap IN.xyz OUT.obj [--k K] [--alpha-factor A] [--offset-factor O]
//
// d = CGAL::compute_average_spacing over K nearest neighbours (CGAL excludes the query point
// itself), alpha = A * d (default A = 6), offset = O * d (default O = 0.5). K defaults to 6, the
// neighbourhood CGAL's own examples average over: with K = 1 (the mean distance to the nearest
// neighbour) random samples sit in clusters, d comes out about 3x smaller, and the wrap falls
// into the gaps between samples (a wheelchair's 10,000 clean points: genus 62 at K = 1, 4 at
// K = 6; an airliner's: 6 shells at K = 1, one genus-0 shell at K = 6). IN is any point format CGAL::IO::read_points reads
// (.xyz, .ply, .off); OUT any format CGAL::IO::write_polygon_mesh writes (.obj, .ply, .off).
// "seconds" counts the spacing and the wrap, not reading or writing, as the Poisson peer's
// time counts its reconstruction only.
#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/boost/graph/IO/polygon_mesh_io.h>
#include <CGAL/IO/read_points.h>
#include <CGAL/Surface_mesh.h>
#include <CGAL/alpha_wrap_3.h>
#include <CGAL/compute_average_spacing.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

using K = CGAL::Exact_predicates_inexact_constructions_kernel;
using Point_3 = K::Point_3;
using Mesh = CGAL::Surface_mesh<Point_3>;

static void usage() {
  std::fprintf(stderr, "usage: alpha_wrap IN.xyz OUT.obj [--k K] [--alpha-factor A] [--offset-factor O]\n");
}

int main(int argc, char** argv) {
  if (argc < 3) {
    usage();
    return 2;
  }
  const std::string in = argv[1], out = argv[2];
  unsigned int k = 6;
  double alpha_factor = 6.0, offset_factor = 0.5;
  for (int i = 3; i < argc; ++i) {
    const bool has_value = i + 1 < argc;
    if (!std::strcmp(argv[i], "--k") && has_value) {
      k = static_cast<unsigned int>(std::atoi(argv[++i]));
    } else if (!std::strcmp(argv[i], "--alpha-factor") && has_value) {
      alpha_factor = std::atof(argv[++i]);
    } else if (!std::strcmp(argv[i], "--offset-factor") && has_value) {
      offset_factor = std::atof(argv[++i]);
    } else {
      usage();
      return 2;
    }
  }
  if (k < 1 || !(alpha_factor > 0) || !(offset_factor > 0)) {
    std::fprintf(stderr, "alpha_wrap: --k must be >= 1 and both factors > 0\n");
    return 2;
  }
  std::vector<Point_3> points;
  if (!CGAL::IO::read_points(in, std::back_inserter(points))) {
    std::fprintf(stderr, "alpha_wrap: cannot read points from %s\n", in.c_str());
    return 1;
  }
  if (points.size() <= k) {
    std::fprintf(stderr, "alpha_wrap: %s has %zu points, needs more than k = %u\n", in.c_str(), points.size(), k);
    return 1;
  }
  const auto start = std::chrono::steady_clock::now();
  const double spacing = CGAL::compute_average_spacing<CGAL::Sequential_tag>(points, k);
  const auto spaced = std::chrono::steady_clock::now();
  if (!(spacing > 0)) {
    std::fprintf(stderr, "alpha_wrap: mean spacing of %s is %g (all points coincide?)\n", in.c_str(), spacing);
    return 1;
  }
  const double alpha = alpha_factor * spacing, offset = offset_factor * spacing;
  Mesh wrap;
  CGAL::alpha_wrap_3(points, alpha, offset, wrap);
  const auto done = std::chrono::steady_clock::now();
  // 9 significant digits: every float32 coordinate survives the text round trip, so the
  // evaluation (which reads float32) sees the wrap's own vertices.
  if (!CGAL::IO::write_polygon_mesh(out, wrap, CGAL::parameters::stream_precision(9))) {
    std::fprintf(stderr, "alpha_wrap: cannot write %s\n", out.c_str());
    return 1;
  }
  const double s_spacing = std::chrono::duration<double>(spaced - start).count();
  const double s_total = std::chrono::duration<double>(done - start).count();
  std::printf(
      "{\"points\": %zu, \"k\": %u, \"spacing\": %.9g, \"alpha\": %.9g, \"offset\": %.9g, \"vertices\": %zu, "
      "\"faces\": %zu, \"seconds_spacing\": %.6f, \"seconds\": %.6f}\n",
      points.size(), k, spacing, alpha, offset, static_cast<size_t>(num_vertices(wrap)),
      static_cast<size_t>(num_faces(wrap)), s_spacing, s_total);
  return 0;
}
