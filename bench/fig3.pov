// fig3.pov -- POV-Ray counterpart of scenes/fig3.json (Figure 3): a glass
// block (ior 2, Fresnel) in front of a mirror bowl on a pedestal, with a
// yellow dome, an orange cone and a red mirror disc, in a curved backdrop.
// 480x270, 4 spp, depth 4.
//
// Tessera tessellates the curved shapes (segments 128/256, smooth normals);
// POV-Ray traces them analytically: open quadrics cut by clipped_by, which,
// like Tessera's partial shapes, leaves them open.

#version 3.7;
#include "tessera.inc"

#declare Yaw = 3.7573963;      // the backdrop's rotation about Z (radians)

TGlobals(<0.05, 0.05, 0.05>, 4)
TCameraEuler(<10.035, 7.743, 3.776>, <1.4055, 0, 2.1866>, THfov(35, 32))
TLight(<13.65, 3.46, 12.47>, <1.0, 0.74, 0.38>, 270)
TLight(<0.59, 14.66, 8.63>, <0.257, 0.404, 1.0>, 150)
TLight(<-7.96, -7.52, 19.51>, <1, 1, 1>, 100)

#macro M_backdrop() TMaterial(<0.112, 0.112, 0.112>, 0, 1000, 0, 1, 2.0, 0) #end
#macro M_pedestal() TMaterial(<0.004, 0.005, 0.02>, 0.5, 200, 0.1, 0, 1.45, 0) #end
#macro M_bowl() TMaterial(<0.033, 0.033, 0.033>, 1, 500, 0.8, 0, 1.45, 0) #end
#macro M_dome() TMaterial(<0.74, 0.41, 0.02>, 1, 300, 0, 0, 1.45, 0) #end
#macro M_cone() TMaterial(<0.9, 0.36, 0.12>, 0.5, 100, 0, 0, 1.45, 0) #end
#macro M_disc() TMaterial(<0.8, 0.16, 0.08>, 0.32, 150, 0.4, 0, 1.45, 0) #end
#macro M_block() TMaterial(<0.01, 0.01, 0.01>, 0.073, 300, 0, 1, 2.0, 0.98) #end

// ground
object { TPlane(302.05, 600) M_backdrop()
         rotate <0, 0, degrees(Yaw)> translate <121.6097, 86.0502, 0> }
// backdrop curve: a quarter of an open cylinder (phimax 90: x > 0, y > 0)
cylinder { <0, 0, -25>, <0, 0, 25>, 3 open
           clipped_by { box { <0, 0, -26>, <4, 4, 26> } }
           M_backdrop()
           rotate <degrees(-1.5707963), 0, 0> rotate <0, 0, degrees(Yaw)>
           translate <-1.6326, -1.1552, 3.0> }
// back wall
object { TPlane(4.05, 50.0) M_backdrop()
         rotate <0, degrees(-1.5707963), 0> rotate <0, 0, degrees(Yaw)>
         translate <-4.0815, -2.8881, 4.975> }
// pedestal
box { <-1.5, -1.5, -1.5>, <1.5, 1.5, 1.5> M_pedestal() translate <0, -0.3, 1.5> }
// mirror bowl: open lower hemisphere
sphere { 0, 1.4 clipped_by { plane { z, 0 } } M_bowl() translate <0, -0.3, 4.2> }
// yellow dome: open upper hemisphere
sphere { 0, 1.0 clipped_by { plane { -z, 0 } } M_dome() translate <1.79, 2.31, 0> }
// orange cone, open base
cone { 0, 0.8, <0, 0, 2.18>, 0 open M_cone() translate <-1.15, 2.2, 0> }
// red mirror disc
disc { 0, z, 1.2 M_disc() translate <-2.09, 4.26, 0.01> }
// the glass block
box { <-0.55, -0.9, -1.0>, <0.55, 0.9, 1.0> M_block() translate <0.18, 3.76, 1.002> }
