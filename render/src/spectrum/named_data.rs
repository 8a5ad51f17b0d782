// @generated once by a throwaway Python script (not kept in the repository) from tables
// transcribed from pbrt-v4's src/pbrt/util/spectrum.cpp (github.com/mmp/pbrt-v4, Apache-2.0):
// the measured conductor data Ag/Al/Au/Cu/MgO/TiO2 _eta/_k and the glass dispersion tables
// Glass*_eta (those from refractiveindex.info, CC0). The CuZn (brass) tables were taken from the
// same pbrt-v4 data as mirrored in github.com/cuteday/KiRaRay src/data/named_spectrum.cpp,
// because the stored pbrt-v4 snapshot predates their addition. Values are the nearest f32 of
// pbrt's (wavelength nm, value) pairs; where several tables share one wavelength grid it is
// stored once. The name list follows pbrt-v4's Spectra::Init(). Do not edit by hand.

//! pbrt-v4's named spectra: measured metal IOR (eta, k), glass IOR and standard illuminants.

// Measured values such as aluminium's k = 6.28 at 516.6 nm are data, not approximations of TAU.
#![allow(clippy::approx_constant)]

use super::illum_data::*;
use super::{NamedKind, NamedSpectrum};

/// Wavelengths (nm) used by "glass-BK7".
#[rustfmt::skip]
pub(super) static GLASS_BK7_LAMBDA: [f32; 29] = [
    300.0, 322.0, 344.0, 366.0, 388.0, 410.0, 432.0, 454.0, 476.0, 498.0, 520.0, 542.0, 564.0,
    586.0, 608.0, 630.0, 652.0, 674.0, 696.0, 718.0, 740.0, 762.0, 784.0, 806.0, 828.0, 850.0,
    872.0, 894.0, 916.0,
];

/// Wavelengths (nm) used by "glass-BAF10".
#[rustfmt::skip]
pub(super) static GLASS_BAF10_LAMBDA: [f32; 27] = [
    350.0, 371.0, 393.0, 414.0, 436.0, 457.0, 479.0, 500.0, 522.0, 543.0, 565.0, 586.0, 608.0,
    629.0, 651.0, 672.0, 694.0, 715.0, 737.0, 758.0, 780.0, 801.0, 823.0, 844.0, 866.0, 887.0,
    909.0,
];

/// Wavelengths (nm) used by "glass-FK51A".
#[rustfmt::skip]
pub(super) static GLASS_FK51A_LAMBDA: [f32; 29] = [
    290.0, 312.0, 334.0, 356.0, 378.0, 400.0, 422.0, 444.0, 466.0, 488.0, 511.0, 533.0, 555.0,
    577.0, 599.0, 621.0, 643.0, 665.0, 687.0, 709.0, 732.0, 754.0, 776.0, 798.0, 820.0, 842.0,
    864.0, 886.0, 908.0,
];

/// Wavelengths (nm) used by "glass-LASF9", "glass-F5", "glass-F11".
#[rustfmt::skip]
pub(super) static GLASS_LASF9_LAMBDA: [f32; 26] = [
    370.0, 391.0, 412.0, 433.0, 455.0, 476.0, 497.0, 519.0, 540.0, 561.0, 583.0, 604.0, 625.0,
    646.0, 668.0, 689.0, 710.0, 732.0, 753.0, 774.0, 796.0, 817.0, 838.0, 859.0, 881.0, 902.0,
];

/// Wavelengths (nm) used by "glass-F10".
#[rustfmt::skip]
pub(super) static GLASS_F10_LAMBDA: [f32; 26] = [
    380.0, 401.0, 422.0, 443.0, 464.0, 486.0, 507.0, 528.0, 549.0, 570.0, 592.0, 613.0, 634.0,
    655.0, 676.0, 698.0, 719.0, 740.0, 761.0, 782.0, 804.0, 825.0, 846.0, 867.0, 888.0, 910.0,
];

/// Wavelengths (nm) used by "metal-Ag-eta", "metal-Ag-k", "metal-Al-eta", "metal-Al-k",
/// "metal-Au-eta", "metal-Au-k", "metal-Cu-eta", "metal-Cu-k".
#[rustfmt::skip]
pub(super) static METAL_AG_LAMBDA: [f32; 56] = [
    298.75705, 302.40042, 306.13376, 309.96045, 313.884, 317.90814, 322.03683, 326.27414,
    330.62448, 335.09238, 339.68268, 344.40048, 349.25122, 354.2405, 359.37442, 364.65933,
    370.10202, 375.70963, 381.48978, 387.45056, 393.60056, 399.94897, 406.5055, 413.28058,
    420.28534, 427.53165, 435.0322, 442.80063, 450.85156, 459.20065, 467.86484, 476.8622,
    486.21246, 495.9367, 506.05786, 516.60077, 527.5922, 539.06165, 551.0408, 563.56445,
    576.6706, 590.4008, 604.80084, 619.9209, 635.8163, 652.5483, 670.18475, 688.80096, 708.481,
    729.31866, 751.41925, 774.9011, 799.89795, 826.56116, 855.0633, 885.60126,
];

/// Wavelengths (nm) used by "metal-CuZn-eta", "metal-CuZn-k".
#[rustfmt::skip]
pub(super) static METAL_CUZN_LAMBDA: [f32; 61] = [
    290.0, 300.0, 310.0, 320.0, 330.0, 340.0, 350.0, 360.0, 370.0, 380.0, 390.0, 400.0, 410.0,
    420.0, 430.0, 440.0, 450.0, 460.0, 470.0, 480.0, 490.0, 500.0, 510.0, 520.0, 530.0, 540.0,
    550.0, 560.0, 570.0, 580.0, 590.0, 600.0, 610.0, 620.0, 630.0, 640.0, 650.0, 660.0, 670.0,
    680.0, 690.0, 700.0, 710.0, 720.0, 730.0, 740.0, 750.0, 760.0, 770.0, 780.0, 790.0, 800.0,
    810.0, 820.0, 830.0, 840.0, 850.0, 860.0, 870.0, 880.0, 890.0,
];

/// Wavelengths (nm) used by "metal-MgO-eta", "metal-MgO-k".
#[rustfmt::skip]
pub(super) static METAL_MGO_LAMBDA: [f32; 30] = [
    309.95, 330.613, 351.119, 355.549, 360.932, 361.142, 364.969, 382.065, 386.712, 393.33798,
    404.634, 430.93503, 435.78198, 457.829, 477.94904, 486.00497, 487.91803, 499.919, 502.35,
    508.53198, 514.44, 546.167, 589.259, 632.874, 643.718, 656.326, 667.636, 690.696, 706.439,
    767.678,
];

/// Wavelengths (nm) used by "metal-TiO2-eta", "metal-TiO2-k".
#[rustfmt::skip]
pub(super) static METAL_TIO2_LAMBDA: [f32; 34] = [
    305.97202, 317.979, 334.991, 344.00702, 359.988, 388.044, 399.93503, 412.031, 419.986,
    439.957, 460.03702, 479.98502, 499.919, 520.05, 539.044, 539.98303, 559.982, 579.888,
    600.09705, 619.9, 640.062, 659.81903, 680.088, 700.056, 719.977, 740.179, 760.14703,
    779.748, 799.87103, 819.97406, 839.9731, 859.778, 879.91504, 899.70996,
];

/// pbrt-v4 "glass-BK7".
#[rustfmt::skip]
pub(super) static GLASS_BK7_ETA: [f32; 29] = [
    1.5527703, 1.54587, 1.5404466, 1.5360905, 1.5325277, 1.5295688, 1.5270784, 1.5249579,
    1.5231332, 1.5215483, 1.5201597, 1.5189335, 1.5178427, 1.5168656, 1.5159847, 1.5151856,
    1.5144566, 1.5137879, 1.5131711, 1.5125993, 1.5120668, 1.5115685, 1.5111002, 1.510658,
    1.510239, 1.5098401, 1.5094591, 1.509094, 1.5087427,
];

/// pbrt-v4 "glass-BAF10".
#[rustfmt::skip]
pub(super) static GLASS_BAF10_ETA: [f32; 27] = [
    1.7126881, 1.704451, 1.6978539, 1.6924597, 1.6879748, 1.6841935, 1.6809677, 1.678187,
    1.6757685, 1.6736475, 1.6717738, 1.6701074, 1.668616, 1.6672736, 1.6660589, 1.664954,
    1.663944, 1.6630169, 1.662162, 1.6613703, 1.6606343, 1.6599475, 1.6593043, 1.6586996,
    1.6581293, 1.6575897, 1.6570774,
];

/// pbrt-v4 "glass-FK51A".
#[rustfmt::skip]
pub(super) static GLASS_FK51A_ETA: [f32; 29] = [
    1.5145777, 1.5092113, 1.5049962, 1.5016154, 1.4988558, 1.4965696, 1.4946507, 1.4930216,
    1.4916244, 1.4904151, 1.4893595, 1.4884311, 1.4876087, 1.4868753, 1.4862173, 1.4856234,
    1.4850844, 1.4845928, 1.484142, 1.4837265, 1.483342, 1.4829847, 1.482651, 1.4823382,
    1.4820437, 1.4817655, 1.4815017, 1.4812506, 1.481011,
];

/// pbrt-v4 "glass-LASF9".
#[rustfmt::skip]
pub(super) static GLASS_LASF9_ETA: [f32; 26] = [
    1.9199725, 1.9057858, 1.8945402, 1.8854122, 1.8778636, 1.8715256, 1.8661363, 1.8615035,
    1.8574835, 1.8539661, 1.8508658, 1.8481148, 1.8456588, 1.843454, 1.8414644, 1.8396605,
    1.8380175, 1.8365148, 1.8351349, 1.833863, 1.8326864, 1.8315942, 1.830577, 1.8296267,
    1.8287361, 1.827899,
];

/// pbrt-v4 "glass-F5".
#[rustfmt::skip]
pub(super) static GLASS_F5_ETA: [f32; 26] = [
    1.728655, 1.7170151, 1.7079037, 1.7005724, 1.6945473, 1.6895111, 1.6852423, 1.6815811,
    1.678409, 1.675636, 1.6731929, 1.6710248, 1.6690885, 1.6673486, 1.665777, 1.6643498,
    1.6630478, 1.6618544, 1.660756, 1.659741, 1.6587993, 1.6579225, 1.6571032, 1.6563349,
    1.6556121, 1.6549301,
];

/// pbrt-v4 "glass-F10".
#[rustfmt::skip]
pub(super) static GLASS_F10_ETA: [f32; 26] = [
    1.7905788, 1.7776074, 1.767362, 1.7590649, 1.7522128, 1.7464635, 1.7415758, 1.7373738,
    1.733726, 1.7305324, 1.7277151, 1.7252129, 1.7229766, 1.7209666, 1.7191505, 1.7175016,
    1.7159977, 1.71462, 1.7133529, 1.712183, 1.7110989, 1.7100908, 1.7091501, 1.7082695,
    1.7074428, 1.7066641,
];

/// pbrt-v4 "glass-F11".
#[rustfmt::skip]
pub(super) static GLASS_F11_ETA: [f32; 26] = [
    1.8700216, 1.8516256, 1.8374708, 1.8262324, 1.8170947, 1.8095242, 1.8031555, 1.7977291,
    1.7930548, 1.7889904, 1.7854266, 1.7822787, 1.7794794, 1.7769752, 1.7747222, 1.772685,
    1.770834, 1.7691447, 1.7675964, 1.7661718, 1.764856, 1.7636362, 1.7625018, 1.7614431,
    1.7604522, 1.7595216,
];

/// pbrt-v4 "metal-Ag-eta".
#[rustfmt::skip]
pub(super) static METAL_AG_ETA: [f32; 56] = [
    1.519, 1.496, 1.4325, 1.323, 1.142062, 0.932, 0.719062, 0.526, 0.388125, 0.294, 0.253313,
    0.238, 0.221438, 0.209, 0.194813, 0.186, 0.192063, 0.2, 0.198063, 0.192, 0.182, 0.173,
    0.172625, 0.173, 0.166688, 0.16, 0.1585, 0.157, 0.151063, 0.144, 0.137313, 0.132, 0.13025,
    0.13, 0.129938, 0.13, 0.130063, 0.129, 0.124375, 0.12, 0.119313, 0.121, 0.1255, 0.131,
    0.136125, 0.14, 0.140063, 0.14, 0.144313, 0.148, 0.145875, 0.143, 0.142563, 0.145, 0.151938,
    0.163,
];

/// pbrt-v4 "metal-Ag-k".
#[rustfmt::skip]
pub(super) static METAL_AG_K: [f32; 56] = [
    1.08, 0.882, 0.761063, 0.647, 0.550875, 0.504, 0.554375, 0.663, 0.818563, 0.986, 1.120687,
    1.24, 1.34525, 1.44, 1.53375, 1.61, 1.641875, 1.67, 1.735, 1.81, 1.87875, 1.95, 2.029375,
    2.11, 2.18625, 2.26, 2.329375, 2.4, 2.47875, 2.56, 2.64, 2.72, 2.798125, 2.88, 2.97375,
    3.07, 3.159375, 3.25, 3.348125, 3.45, 3.55375, 3.66, 3.76625, 3.88, 4.010625, 4.15,
    4.293125, 4.44, 4.58625, 4.74, 4.908125, 5.09, 5.28875, 5.5, 5.720624, 5.95,
];

/// pbrt-v4 "metal-Al-eta".
#[rustfmt::skip]
pub(super) static METAL_AL_ETA: [f32; 56] = [
    0.273375, 0.28, 0.286813, 0.294, 0.301875, 0.31, 0.317875, 0.326, 0.33475, 0.344, 0.353813,
    0.364, 0.374375, 0.385, 0.39575, 0.407, 0.419125, 0.432, 0.445688, 0.46, 0.474688, 0.49,
    0.506188, 0.523, 0.540063, 0.558, 0.577313, 0.598, 0.620313, 0.644, 0.668625, 0.695,
    0.72375, 0.755, 0.789, 0.826, 0.867, 0.912, 0.963, 1.02, 1.08, 1.15, 1.22, 1.3, 1.39, 1.49,
    1.6, 1.74, 1.91, 2.14, 2.41, 2.63, 2.8, 2.74, 2.58, 2.24,
];

/// pbrt-v4 "metal-Al-k".
#[rustfmt::skip]
pub(super) static METAL_AL_K: [f32; 56] = [
    3.59375, 3.64, 3.689375, 3.74, 3.789375, 3.84, 3.894375, 3.95, 4.005, 4.06, 4.11375, 4.17,
    4.23375, 4.3, 4.365, 4.43, 4.49375, 4.56, 4.63375, 4.71, 4.784375, 4.86, 4.938125, 5.02,
    5.10875, 5.2, 5.29, 5.38, 5.48, 5.58, 5.69, 5.8, 5.915, 6.03, 6.15, 6.28, 6.42, 6.55, 6.7,
    6.85, 7.0, 7.15, 7.31, 7.48, 7.65, 7.82, 8.01, 8.21, 8.39, 8.57, 8.62, 8.6, 8.45, 8.31,
    8.21, 8.21,
];

/// pbrt-v4 "metal-Au-eta".
#[rustfmt::skip]
pub(super) static METAL_AU_ETA: [f32; 56] = [
    1.795, 1.812, 1.822625, 1.83, 1.837125, 1.84, 1.83425, 1.824, 1.812, 1.798, 1.782, 1.766,
    1.7525, 1.74, 1.727625, 1.716, 1.705875, 1.696, 1.68475, 1.674, 1.666, 1.658, 1.64725,
    1.636, 1.628, 1.616, 1.59625, 1.562, 1.502125, 1.426, 1.345875, 1.242, 1.08675, 0.916,
    0.7545, 0.608, 0.49175, 0.402, 0.3455, 0.306, 0.267625, 0.236, 0.212375, 0.194, 0.17775,
    0.166, 0.161, 0.16, 0.160875, 0.164, 0.1695, 0.176, 0.181375, 0.188, 0.198125, 0.21,
];

/// pbrt-v4 "metal-Au-k".
#[rustfmt::skip]
pub(super) static METAL_AU_K: [f32; 56] = [
    1.920375, 1.92, 1.918875, 1.916, 1.911375, 1.904, 1.891375, 1.878, 1.86825, 1.86, 1.85175,
    1.846, 1.84525, 1.848, 1.852375, 1.862, 1.883, 1.906, 1.9225, 1.936, 1.94775, 1.956,
    1.959375, 1.958, 1.951375, 1.94, 1.9245, 1.904, 1.875875, 1.846, 1.814625, 1.796, 1.797375,
    1.84, 1.9565, 2.12, 2.32625, 2.54, 2.730625, 2.88, 2.940625, 2.97, 3.015, 3.06, 3.07, 3.15,
    3.445812, 3.8, 4.087687, 4.357, 4.610188, 4.86, 5.125813, 5.39, 5.63125, 5.88,
];

/// pbrt-v4 "metal-Cu-eta".
#[rustfmt::skip]
pub(super) static METAL_CU_ETA: [f32; 56] = [
    1.400313, 1.38, 1.358438, 1.34, 1.329063, 1.325, 1.3325, 1.34, 1.334375, 1.325, 1.317812,
    1.31, 1.300313, 1.29, 1.281563, 1.27, 1.249062, 1.225, 1.2, 1.18, 1.174375, 1.175, 1.1775,
    1.18, 1.178125, 1.175, 1.172812, 1.17, 1.165312, 1.16, 1.155312, 1.15, 1.142812, 1.135,
    1.131562, 1.12, 1.092437, 1.04, 0.950375, 0.826, 0.645875, 0.468, 0.35125, 0.272, 0.230813,
    0.214, 0.20925, 0.213, 0.21625, 0.223, 0.2365, 0.25, 0.254188, 0.26, 0.28, 0.3,
];

/// pbrt-v4 "metal-Cu-k".
#[rustfmt::skip]
pub(super) static METAL_CU_K: [f32; 56] = [
    1.662125, 1.687, 1.703313, 1.72, 1.744563, 1.77, 1.791625, 1.81, 1.822125, 1.834, 1.85175,
    1.872, 1.89425, 1.916, 1.931688, 1.95, 1.972438, 2.015, 2.121562, 2.21, 2.177188, 2.13,
    2.160063, 2.21, 2.249938, 2.289, 2.326, 2.362, 2.397625, 2.433, 2.469187, 2.504, 2.535875,
    2.564, 2.589625, 2.605, 2.595562, 2.583, 2.5765, 2.599, 2.678062, 2.809, 3.01075, 3.24,
    3.458187, 3.67, 3.863125, 4.05, 4.239563, 4.43, 4.619563, 4.817, 5.034125, 5.26, 5.485625,
    5.717,
];

/// pbrt-v4 "metal-CuZn-eta".
#[rustfmt::skip]
pub(super) static METAL_CUZN_ETA: [f32; 61] = [
    1.358, 1.388, 1.419, 1.446, 1.473, 1.494, 1.504, 1.503, 1.497, 1.487, 1.471, 1.445, 1.405,
    1.35, 1.278, 1.191, 1.094, 0.994, 0.9, 0.816, 0.745, 0.686, 0.639, 0.602, 0.573, 0.549,
    0.527, 0.505, 0.484, 0.468, 0.46, 0.45, 0.452, 0.449, 0.445, 0.444, 0.444, 0.445, 0.444,
    0.444, 0.445, 0.446, 0.448, 0.45, 0.452, 0.455, 0.457, 0.458, 0.46, 0.464, 0.469, 0.473,
    0.478, 0.481, 0.483, 0.486, 0.49, 0.494, 0.5, 0.507, 0.515,
];

/// pbrt-v4 "metal-CuZn-k".
#[rustfmt::skip]
pub(super) static METAL_CUZN_K: [f32; 61] = [
    1.688, 1.731, 1.764, 1.789, 1.807, 1.815, 1.815, 1.815, 1.818, 1.818, 1.813, 1.805, 1.794,
    1.786, 1.784, 1.797, 1.829, 1.883, 1.957, 2.046, 2.145, 2.25, 2.358, 2.464, 2.568, 2.668,
    2.765, 2.86, 2.958, 3.059, 3.159, 3.253, 3.345, 3.434, 3.522, 3.609, 3.695, 3.778, 3.86,
    3.943, 4.025, 4.106, 4.186, 4.266, 4.346, 4.424, 4.501, 4.579, 4.657, 4.737, 4.814, 4.89,
    4.965, 5.039, 5.115, 5.192, 5.269, 5.346, 5.423, 5.5, 5.575,
];

/// pbrt-v4 "metal-MgO-eta".
#[rustfmt::skip]
pub(super) static METAL_MGO_ETA: [f32; 30] = [
    1.798, 1.785, 1.7768, 1.7755, 1.7732, 1.77318, 1.77186, 1.7668, 1.7655, 1.7638, 1.76104,
    1.7557, 1.75471, 1.7512, 1.7483, 1.74711, 1.7469, 1.7454, 1.7453, 1.74446, 1.7439, 1.74077,
    1.73737, 1.7346, 1.734, 1.73335, 1.73277, 1.73191, 1.73101, 1.72872,
];

/// pbrt-v4 "metal-MgO-k".
#[rustfmt::skip]
pub(super) static METAL_MGO_K: [f32; 30] = [
    0.0, 0.0, 0.0, 1e-06, 1e-06, 1e-06, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
    0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
];

/// pbrt-v4 "metal-TiO2-eta".
#[rustfmt::skip]
pub(super) static METAL_TIO2_ETA: [f32; 34] = [
    3.84, 5.38, 4.22, 4.36, 3.87, 3.49, 3.4, 3.24, 3.29, 3.2, 3.13, 3.08, 3.03, 3.0, 2.95, 2.97,
    2.94, 2.92, 2.9, 2.88, 2.87, 2.85, 2.84, 2.83, 2.82, 2.81, 2.81, 2.8, 2.79, 2.79, 2.78,
    2.78, 2.77, 2.77,
];

/// pbrt-v4 "metal-TiO2-k".
#[rustfmt::skip]
pub(super) static METAL_TIO2_K: [f32; 34] = [
    1.95, 2.18, 0.788, 0.0, 0.251, 0.0, 0.0, 0.022, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
    0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
];

/// Every named spectrum rayfarm knows, in pbrt-v4's order.
pub(super) static NAMED: [NamedSpectrum; 36] = [
    NamedSpectrum {
        name: "glass-BK7",
        kind: NamedKind::DielectricEta,
        lambdas: &GLASS_BK7_LAMBDA,
        values: &GLASS_BK7_ETA,
    },
    NamedSpectrum {
        name: "glass-BAF10",
        kind: NamedKind::DielectricEta,
        lambdas: &GLASS_BAF10_LAMBDA,
        values: &GLASS_BAF10_ETA,
    },
    NamedSpectrum {
        name: "glass-FK51A",
        kind: NamedKind::DielectricEta,
        lambdas: &GLASS_FK51A_LAMBDA,
        values: &GLASS_FK51A_ETA,
    },
    NamedSpectrum {
        name: "glass-LASF9",
        kind: NamedKind::DielectricEta,
        lambdas: &GLASS_LASF9_LAMBDA,
        values: &GLASS_LASF9_ETA,
    },
    NamedSpectrum {
        name: "glass-F5",
        kind: NamedKind::DielectricEta,
        lambdas: &GLASS_LASF9_LAMBDA,
        values: &GLASS_F5_ETA,
    },
    NamedSpectrum {
        name: "glass-F10",
        kind: NamedKind::DielectricEta,
        lambdas: &GLASS_F10_LAMBDA,
        values: &GLASS_F10_ETA,
    },
    NamedSpectrum {
        name: "glass-F11",
        kind: NamedKind::DielectricEta,
        lambdas: &GLASS_LASF9_LAMBDA,
        values: &GLASS_F11_ETA,
    },
    NamedSpectrum {
        name: "metal-Ag-eta",
        kind: NamedKind::ConductorEta,
        lambdas: &METAL_AG_LAMBDA,
        values: &METAL_AG_ETA,
    },
    NamedSpectrum {
        name: "metal-Ag-k",
        kind: NamedKind::ConductorK,
        lambdas: &METAL_AG_LAMBDA,
        values: &METAL_AG_K,
    },
    NamedSpectrum {
        name: "metal-Al-eta",
        kind: NamedKind::ConductorEta,
        lambdas: &METAL_AG_LAMBDA,
        values: &METAL_AL_ETA,
    },
    NamedSpectrum {
        name: "metal-Al-k",
        kind: NamedKind::ConductorK,
        lambdas: &METAL_AG_LAMBDA,
        values: &METAL_AL_K,
    },
    NamedSpectrum {
        name: "metal-Au-eta",
        kind: NamedKind::ConductorEta,
        lambdas: &METAL_AG_LAMBDA,
        values: &METAL_AU_ETA,
    },
    NamedSpectrum {
        name: "metal-Au-k",
        kind: NamedKind::ConductorK,
        lambdas: &METAL_AG_LAMBDA,
        values: &METAL_AU_K,
    },
    NamedSpectrum {
        name: "metal-Cu-eta",
        kind: NamedKind::ConductorEta,
        lambdas: &METAL_AG_LAMBDA,
        values: &METAL_CU_ETA,
    },
    NamedSpectrum {
        name: "metal-Cu-k",
        kind: NamedKind::ConductorK,
        lambdas: &METAL_AG_LAMBDA,
        values: &METAL_CU_K,
    },
    NamedSpectrum {
        name: "metal-CuZn-eta",
        kind: NamedKind::ConductorEta,
        lambdas: &METAL_CUZN_LAMBDA,
        values: &METAL_CUZN_ETA,
    },
    NamedSpectrum {
        name: "metal-CuZn-k",
        kind: NamedKind::ConductorK,
        lambdas: &METAL_CUZN_LAMBDA,
        values: &METAL_CUZN_K,
    },
    NamedSpectrum {
        name: "metal-MgO-eta",
        kind: NamedKind::ConductorEta,
        lambdas: &METAL_MGO_LAMBDA,
        values: &METAL_MGO_ETA,
    },
    NamedSpectrum {
        name: "metal-MgO-k",
        kind: NamedKind::ConductorK,
        lambdas: &METAL_MGO_LAMBDA,
        values: &METAL_MGO_K,
    },
    NamedSpectrum {
        name: "metal-TiO2-eta",
        kind: NamedKind::ConductorEta,
        lambdas: &METAL_TIO2_LAMBDA,
        values: &METAL_TIO2_ETA,
    },
    NamedSpectrum {
        name: "metal-TiO2-k",
        kind: NamedKind::ConductorK,
        lambdas: &METAL_TIO2_LAMBDA,
        values: &METAL_TIO2_K,
    },
    NamedSpectrum {
        name: "stdillum-A",
        kind: NamedKind::Illuminant,
        lambdas: &GRID_300_780,
        values: &ILLUM_A,
    },
    NamedSpectrum {
        name: "stdillum-D50",
        kind: NamedKind::Illuminant,
        lambdas: &GRID_300_780,
        values: &ILLUM_D50,
    },
    NamedSpectrum {
        name: "stdillum-D65",
        kind: NamedKind::Illuminant,
        lambdas: &GRID_300_780,
        values: &ILLUM_D65,
    },
    NamedSpectrum {
        name: "stdillum-F1",
        kind: NamedKind::Illuminant,
        lambdas: &GRID_380_780,
        values: &ILLUM_F1,
    },
    NamedSpectrum {
        name: "stdillum-F2",
        kind: NamedKind::Illuminant,
        lambdas: &GRID_380_780,
        values: &ILLUM_F2,
    },
    NamedSpectrum {
        name: "stdillum-F3",
        kind: NamedKind::Illuminant,
        lambdas: &GRID_380_780,
        values: &ILLUM_F3,
    },
    NamedSpectrum {
        name: "stdillum-F4",
        kind: NamedKind::Illuminant,
        lambdas: &GRID_380_780,
        values: &ILLUM_F4,
    },
    NamedSpectrum {
        name: "stdillum-F5",
        kind: NamedKind::Illuminant,
        lambdas: &GRID_380_780,
        values: &ILLUM_F5,
    },
    NamedSpectrum {
        name: "stdillum-F6",
        kind: NamedKind::Illuminant,
        lambdas: &GRID_380_780,
        values: &ILLUM_F6,
    },
    NamedSpectrum {
        name: "stdillum-F7",
        kind: NamedKind::Illuminant,
        lambdas: &GRID_380_780,
        values: &ILLUM_F7,
    },
    NamedSpectrum {
        name: "stdillum-F8",
        kind: NamedKind::Illuminant,
        lambdas: &GRID_380_780,
        values: &ILLUM_F8,
    },
    NamedSpectrum {
        name: "stdillum-F9",
        kind: NamedKind::Illuminant,
        lambdas: &GRID_380_780,
        values: &ILLUM_F9,
    },
    NamedSpectrum {
        name: "stdillum-F10",
        kind: NamedKind::Illuminant,
        lambdas: &GRID_380_780,
        values: &ILLUM_F10,
    },
    NamedSpectrum {
        name: "stdillum-F11",
        kind: NamedKind::Illuminant,
        lambdas: &GRID_380_780,
        values: &ILLUM_F11,
    },
    NamedSpectrum {
        name: "stdillum-F12",
        kind: NamedKind::Illuminant,
        lambdas: &GRID_380_780,
        values: &ILLUM_F12,
    },
];
