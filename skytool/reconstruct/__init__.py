"""3D clouds from one whole-sky HDR image and its cloud labels (``skytool reconstruct-clouds``).

The steps:

1. **Working grid.** The image and its labels are area-averaged onto a lat-long grid of the upper
   hemisphere (``Quality.work_width`` wide): a target radiance and a majority label per work pixel.
   Masked pixels (saturation, NaN, glare, outside a fisheye) do not count.
2. **Sky behind the clouds.** A clear-sky fit (Hosek-Wilkie turbidity, exposure scale, colour gains
   and a smooth correction, :mod:`skytool.sky.skyfit`) to the clear pixels. It falls back, and
   says so, when fewer than 200 are clear (overcast). The fitted scale also sets the sunlight, as
   Hosek-Wilkie's solar radiance times the scale.
3. **Clixels.** Every cloud pixel is lifted along its ray to the cloud base of its type over the curved
   Earth (:func:`distance_to_height`), and a column of the type's thickness is raised there. The
   volume holds every voxel whose centre, seen from the camera, falls on a pixel of the type whose
   layer holds the voxel's height: the camera's view of the layer, carved by the labels. So the
   reconstruction covers the cloud pixels and nothing else, at any elevation. Water clouds (cumulus,
   stratocumulus, overcast) get water-droplet optics and ice (cirrus) its own (:mod:`skytool.clouds.types`).
   - *Shape prior* (``shape="heaps"``, :func:`heap_map`): the view does not say how deep a cloud runs
     along it. A cumulus column must be cumulus in the view from the flat base up, and each heap (a
     connected patch of the base) is a dome ``HEAP_ASPECT`` times as deep as it is wide, and on the
     side away from the sun a long run of cumulus pixels down one azimuth stands as towers a heap wide
     where the heaps' sunlit faces are (:func:`towers`); ``"hull"`` keeps the whole view of the layer.
   - *Parts.* Layers that lie close together share a box (:func:`layer_groups`); cirrus, 6.6 km above
     cumulus, gets its own, so that each box spends its ``Quality.layers`` voxels on its own clouds.
   - *Nested grids.* Seen from below, a cloud overhead is six times nearer than one at 10 deg
     elevation, and a work pixel spans that much less of it. Each box is therefore a set of nested
     levels (:func:`nested_boxes`), every one ``NEST_RATIO`` times finer than the ring around it, until
     a voxel is about a work pixel across at the base overhead. A coarse voxel overhead would spread
     a cloud's edge over the clear pixels beside it. The parts use nearest lookup, so that they meet
     without blending.
4. **Optimisation.** One log-density per cloud pixel scales the extinction of the voxels that project
   onto it (times sin(elevation), so that a slanting ray meets about the optical depth of a vertical
   one; at least ``HEAP_ASPECT`` through a tower). The volume is path-traced from the camera with
   skytool's renderer: multiple scattering, sunlight of the strength and colour that reaches each
   point's height, the fitted sky as the light of escaping paths, and so the light scattered between
   clouds.
   - *Response.* The whole field is rendered at a few uniform log-densities (``Quality.levels``). Each
     pixel's luminance, smoothed over its cloud neighbours, against the log-density is its response
     curve, interpolated in log luminance (:func:`floor_curves`).
   - *Solve.* Each pixel takes the log-density whose response is closest to its target luminance and
     colour. Luminance alone does not tell a thin cloud (the sky through it) from a thick one (its
     shaded base); the colour does, blue against white (:func:`solve_densities`).
   - *Refine.* The field is rendered at the chosen densities. Neighbours now differ from the uniform
     fields of the response, so each pixel's curve is scaled by the mean (over the refinements) of
     what its render showed against what the curves predicted (both smoothed alike), and the pixels
     solve again.
   The densities with the lowest error so far are kept (smoothed, so that the renderer's noise does
   not pick them), and Ctrl-C stops with them.
5. **Error.** The re-rendering error is estimated without the renderer's noise: the product of the
   errors of two independent renders has the squared error of the expected rendering as its mean.

Masked pixels among clouds (glare around a sun behind cloud, saturation) take the nearest label and
density, so the volume has no holes there; a visible solar disc stays clear unless it is seen
through cirrus (:func:`disc_label`), and no water-cloud voxel stays on its ray, even where the gap
is narrower than a work pixel (:func:`clear_sun_ray`). Through cirrus, the disc's own brightness,
against the fitted sky's sunlight, measures the cirrus' transmittance towards the sun
(:func:`disc_transmittance`), and the cirrus around the sun takes the density that passes it
(:func:`disc_core`).
"""
