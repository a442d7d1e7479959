//! A small chart model, drawn the same way on both backends ([`super::draw`]): a figure is
//! one or more panels side by side, a panel a set of series with its axes and legend.

use plotters::prelude::*;

use super::theme::{SIZE, STACKED_PANEL_HEIGHT};

/// How a series is drawn.
#[derive(Clone, Copy, PartialEq)]
pub(super) enum Style {
    Line,
    Dashed,
    Markers,
    LineMarkers,
    /// Filled down to y = 0 (a stacked histogram draws its cumulative layers tallest first).
    Area,
}

/// One series: its points, look and legend label (none: not in the legend).
pub(super) struct Series {
    pub(super) label: Option<String>,
    pub(super) pts: Vec<(f64, f64)>,
    pub(super) color: RGBColor,
    pub(super) style: Style,
    pub(super) width: u32,
}

impl Series {
    /// A series 2 px wide; an empty label keeps it out of the legend.
    pub(super) fn new(label: impl Into<String>, pts: Vec<(f64, f64)>, color: RGBColor, style: Style) -> Series {
        let label = label.into();
        Series {
            label: (!label.is_empty()).then_some(label),
            pts,
            color,
            style,
            width: 2,
        }
    }
    /// The same series `w` px wide.
    pub(super) fn width(mut self, w: u32) -> Series {
        self.width = w;
        self
    }
}

/// Where a panel's legend sits: the preferred corner if no data is under it, else the first
/// free corner, else the preferred upper corner with head room added above the data.
#[derive(Clone, Copy, PartialEq)]
pub(super) enum Corner {
    UpperLeft,
    UpperRight,
    LowerLeft,
    LowerRight,
}

impl Corner {
    /// plotters' name for it.
    pub(super) fn position(self) -> SeriesLabelPosition {
        match self {
            Corner::UpperLeft => SeriesLabelPosition::UpperLeft,
            Corner::UpperRight => SeriesLabelPosition::UpperRight,
            Corner::LowerLeft => SeriesLabelPosition::LowerLeft,
            Corner::LowerRight => SeriesLabelPosition::LowerRight,
        }
    }
}

/// One chart: title, axes and series.
pub(super) struct Panel {
    pub(super) title: String,
    pub(super) x_desc: String,
    pub(super) y_desc: String,
    pub(super) log_x: bool,
    pub(super) x_range: Option<(f64, f64)>,
    pub(super) y_range: Option<(f64, f64)>,
    /// Force 0 into the y range.
    pub(super) y_zero: bool,
    pub(super) legend: Corner,
    /// Names of the whole numbers 1, 2, … of the x axis (a panel over basis terms): labelled
    /// by these, other ticks unlabelled. Empty: numbers as they are.
    pub(super) x_names: Vec<String>,
    pub(super) series: Vec<Series>,
}

impl Panel {
    /// An empty panel: linear axes fitted to the data, legend preferably upper right.
    pub(super) fn new(title: impl Into<String>, x_desc: &str, y_desc: &str) -> Panel {
        Panel {
            title: title.into(),
            x_desc: x_desc.into(),
            y_desc: y_desc.into(),
            log_x: false,
            x_range: None,
            y_range: None,
            y_zero: false,
            legend: Corner::UpperRight,
            x_names: Vec::new(),
            series: Vec::new(),
        }
    }
}

/// One figure, written as NAME.png and NAME.svg.
pub(super) struct Figure {
    pub(super) name: String,
    pub(super) panels: Vec<Panel>,
    /// The panels one above the other (sharing their time axis), not side by side.
    pub(super) stack: bool,
}

impl Figure {
    /// A figure of one panel.
    pub(super) fn single(name: &str, panel: Panel) -> Figure {
        Figure::row(name, vec![panel])
    }

    /// Panels side by side.
    pub(super) fn row(name: &str, panels: Vec<Panel>) -> Figure {
        Figure {
            name: name.into(),
            panels,
            stack: false,
        }
    }

    /// Panels one above the other.
    pub(super) fn column(name: &str, panels: Vec<Panel>) -> Figure {
        Figure {
            name: name.into(),
            panels,
            stack: true,
        }
    }

    /// Its size in pixels: [`SIZE`], taller for a column of panels ([`STACKED_PANEL_HEIGHT`]
    /// each).
    pub(super) fn size(&self) -> (u32, u32) {
        let k = self.panels.len() as u32;
        if self.stack && k > 1 {
            (SIZE.0, SIZE.1.max(k * STACKED_PANEL_HEIGHT))
        } else {
            SIZE
        }
    }
}
