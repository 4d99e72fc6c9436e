// vcr renderer: Blinn-Phong with one directional light, a PCF shadow map, ambient sky light,
// and a procedural grid on the work surface.

struct Globals {
    view_proj: mat4x4<f32>,
    light_view_proj: mat4x4<f32>,
    // xyz: unit vector towards the light; w: shadow map texel size.
    light_dir: vec4<f32>,
    camera_pos: vec4<f32>,
    sky: vec4<f32>,
    // xy: the view's size in pixels; z: the outlines' width in pixels.
    viewport: vec4<f32>,
};

@group(0) @binding(0) var<uniform> g: Globals;
@group(0) @binding(1) var shadow_map: texture_depth_2d;
@group(0) @binding(2) var shadow_sampler: sampler_comparison;

struct VertexIn {
    @location(0) position: vec3<f32>,
    @location(1) normal: vec3<f32>,
};

// Each item's instance, for every pipeline: its model and normal matrices, colour, material.
struct InstanceIn {
    @location(2) m0: vec4<f32>,
    @location(3) m1: vec4<f32>,
    @location(4) m2: vec4<f32>,
    @location(5) m3: vec4<f32>,
    @location(6) n0: vec3<f32>,
    @location(7) n1: vec3<f32>,
    @location(8) n2: vec3<f32>,
    @location(9) color: vec4<f32>,
    // x: specular strength, y: shininess, z: grid (1 = draw), w: depth pushed away from the
    // camera in metres (translucent overlays, so that they yield where they meet a solid surface)
    @location(10) material: vec4<f32>,
};

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) world: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) color: vec4<f32>,
    @location(3) material: vec4<f32>,
    @location(4) light_clip: vec4<f32>,
};

@vertex
fn vs_main(v: VertexIn, i: InstanceIn) -> VertexOut {
    let model = mat4x4<f32>(i.m0, i.m1, i.m2, i.m3);
    let normal_matrix = mat3x3<f32>(i.n0, i.n1, i.n2);
    let world = model * vec4<f32>(v.position, 1.0);
    var out: VertexOut;
    let clip = g.view_proj * world;
    out.clip = clip;
    if (i.material.w > 0.0) {
        // Only the depth moves: the overlay lands on the same pixels, nearer the far plane.
        let away = normalize(world.xyz - g.camera_pos.xyz) * i.material.w;
        let pushed = g.view_proj * vec4<f32>(world.xyz + away, 1.0);
        out.clip = vec4<f32>(clip.xy, pushed.z / pushed.w * clip.w, clip.w);
    }
    out.world = world.xyz;
    out.normal = normalize(normal_matrix * v.normal);
    out.color = i.color;
    out.material = i.material;
    out.light_clip = g.light_view_proj * world;
    return out;
}

@vertex
fn vs_shadow(v: VertexIn, i: InstanceIn) -> @builtin(position) vec4<f32> {
    let model = mat4x4<f32>(i.m0, i.m1, i.m2, i.m3);
    return g.light_view_proj * model * vec4<f32>(v.position, 1.0);
}

fn shadow_factor(light_clip: vec4<f32>, n_dot_l: f32) -> f32 {
    let ndc = light_clip.xyz / light_clip.w;
    let uv = vec2<f32>(ndc.x * 0.5 + 0.5, 0.5 - ndc.y * 0.5);
    // Slope-scaled bias against acne on surfaces turned away from the light.
    let bias = 0.0015 + 0.004 * (1.0 - n_dot_l);
    let depth = ndc.z - bias;
    // One comparison, which the linear sampler makes a 2×2 PCF: four (a 4×4 PCF) cost a fifth of
    // the model view's frame in software rendering, for shadow edges a little harder.
    let lit = textureSampleCompareLevel(shadow_map, shadow_sampler, uv, depth);
    let inside = all(uv >= vec2<f32>(0.0)) && all(uv <= vec2<f32>(1.0)) && ndc.z <= 1.0;
    return select(1.0, lit, inside);
}

fn grid(world: vec3<f32>) -> f32 {
    // Lines every 0.5 m, a heavier one every 2.5 m, anti-aliased with screen-space derivatives.
    let p = world.xz;
    let fine = abs(fract(p / 0.5 - 0.5) - 0.5) / fwidth(p / 0.5);
    let coarse = abs(fract(p / 2.5 - 0.5) - 0.5) / fwidth(p / 2.5);
    let fine_line = 1.0 - min(min(fine.x, fine.y), 1.0);
    let coarse_line = 1.0 - min(min(coarse.x, coarse.y), 1.0);
    return max(0.35 * fine_line, 0.7 * coarse_line);
}


fn n_dot_l(n: vec3<f32>) -> f32 {
    return max(dot(n, normalize(g.light_dir.xyz)), 0.0);
}

// Blinn-Phong under the hemisphere's ambient light, the sun's share times `shadow`.
fn shade(in: VertexOut, n: vec3<f32>, base: vec3<f32>, shadow: f32) -> vec4<f32> {
    let l = normalize(g.light_dir.xyz);
    let v = normalize(g.camera_pos.xyz - in.world);
    let lit = n_dot_l(n);
    // Hemisphere ambient: sky above, ground bounce below.
    let hemi = 0.5 + 0.5 * n.y;
    let ambient = mix(vec3<f32>(0.20, 0.19, 0.17), g.sky.rgb * 0.55, hemi);
    let h = normalize(l + v);
    let spec = in.material.x * pow(max(dot(n, h), 0.0), in.material.y) * lit;
    let color = base * (ambient + vec3<f32>(1.0, 0.97, 0.92) * lit * shadow) + spec * shadow;
    return vec4<f32>(color, in.color.a);
}

// The solid parts: lit and shadowed. (Back faces are culled: a normal needs no turning.)
@fragment
fn fs_main(in: VertexOut) -> @location(0) vec4<f32> {
    let n = normalize(in.normal);
    return shade(in, n, in.color.rgb, shadow_factor(in.light_clip, n_dot_l(n)));
}

// The work surface: the solid's shading over its grid (a pipeline of its own, so that no other
// part pays for the grid's derivatives).
@fragment
fn fs_floor(in: VertexOut) -> @location(0) vec4<f32> {
    let n = normalize(in.normal);
    let base = mix(in.color.rgb, vec3<f32>(0.25, 0.27, 0.30), grid(in.world) * in.material.z);
    return shade(in, n, base, shadow_factor(in.light_clip, n_dot_l(n)));
}

// The translucent overlays (the delayed and the predicted machine): a tint, lit but not
// shadowed, which in software rendering would cost a shadow lookup under each of them.
@fragment
fn fs_ghost(in: VertexOut) -> @location(0) vec4<f32> {
    return shade(in, normalize(in.normal), in.color.rgb, 1.0);
}

// Outlines: each feature edge a quad, its corners pushed across the edge's direction on the
// screen by half the line width (g.viewport: the view's size in pixels, the width).
struct EdgeIn {
    @location(0) position: vec3<f32>,
    @location(1) other: vec3<f32>,
    @location(11) side: f32,
};

struct OutlineOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) color: vec4<f32>,
};

@vertex
fn vs_outline(v: EdgeIn, i: InstanceIn) -> OutlineOut {
    let model = mat4x4<f32>(i.m0, i.m1, i.m2, i.m3);
    let here = g.view_proj * model * vec4<f32>(v.position, 1.0);
    let there = g.view_proj * model * vec4<f32>(v.other, 1.0);
    let half = 0.5 * g.viewport.xy;
    let a = here.xy / max(here.w, 1e-6) * half;
    let b = there.xy / max(there.w, 1e-6) * half;
    var d = b - a;
    if (dot(d, d) < 1e-12) {
        d = vec2<f32>(1.0, 0.0);
    }
    let n = normalize(vec2<f32>(-d.y, d.x));
    let pushed = a + n * v.side * 0.5 * g.viewport.z;
    var out: OutlineOut;
    out.clip = vec4<f32>(pushed / half * here.w, here.z, here.w);
    out.color = i.color;
    return out;
}

@fragment
fn fs_outline(in: OutlineOut) -> @location(0) vec4<f32> {
    return in.color;
}
