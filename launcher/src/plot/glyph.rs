//! PNG text rendering with the embedded font.

use plotters::prelude::DrawingBackend;
use plotters_backend::{
    BackendColor, BackendCoord, BackendStyle, BackendTextStyle, DrawingErrorKind,
};

/// A backend that draws text itself with ab_glyph (correct glyph bearings
/// and kerning; plotters' own ab_glyph text drops the left side bearing),
/// and delegates everything else. Used for the PNG; the SVG keeps `<text>`.
pub(super) struct GlyphText<DB> {
    pub(super) inner: DB,
}

struct Fonts {
    regular: ab_glyph::FontRef<'static>,
    bold: ab_glyph::FontRef<'static>,
}

fn fonts() -> &'static Fonts {
    static F: std::sync::OnceLock<Fonts> = std::sync::OnceLock::new();
    F.get_or_init(|| Fonts {
        regular: ab_glyph::FontRef::try_from_slice(dejavu::sans::regular())
            .expect("embedded DejaVu Sans"),
        bold: ab_glyph::FontRef::try_from_slice(dejavu::sans::bold())
            .expect("embedded DejaVu Sans Bold"),
    })
}

/// Lays out `text` at pixel scale `size`: (width, height, ascent) and, if
/// `draw` is given, calls it with every covered pixel of the unrotated
/// box whose top-left corner is (0, 0).
fn glyph_layout(
    text: &str,
    size: f64,
    bold: bool,
    mut draw: Option<&mut dyn FnMut(i32, i32, f32)>,
) -> (i32, i32) {
    use ab_glyph::{Font, ScaleFont};
    let f = fonts();
    let font = if bold { &f.bold } else { &f.regular };
    let sf = font.as_scaled(ab_glyph::PxScale::from(size as f32));
    let ascent = sf.ascent();
    let mut caret = 0f32;
    let mut prev: Option<ab_glyph::GlyphId> = None;
    for c in text.chars() {
        let id = sf.glyph_id(c);
        if let Some(p) = prev {
            caret += sf.kern(p, id);
        }
        if let Some(d) = draw.as_mut() {
            let g = id.with_scale_and_position(sf.scale(), ab_glyph::point(caret, ascent));
            if let Some(o) = font.outline_glyph(g) {
                let b = o.px_bounds();
                let (bx, by) = (b.min.x as i32, b.min.y as i32);
                o.draw(|x, y, cov| d(bx + x as i32, by + y as i32, cov));
            }
        }
        caret += sf.h_advance(id);
        prev = Some(id);
    }
    (
        caret.ceil() as i32,
        (sf.ascent() - sf.descent()).ceil() as i32,
    )
}

/// The width in pixels of `text` at `size`.
pub(super) fn text_width(text: &str, size: f64, bold: bool) -> f64 {
    glyph_layout(text, size, bold, None).0 as f64
}

impl<DB: DrawingBackend> DrawingBackend for GlyphText<DB> {
    type ErrorType = DB::ErrorType;
    fn get_size(&self) -> (u32, u32) {
        self.inner.get_size()
    }
    fn ensure_prepared(&mut self) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.ensure_prepared()
    }
    fn present(&mut self) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.present()
    }
    fn draw_pixel(
        &mut self,
        point: BackendCoord,
        color: BackendColor,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.draw_pixel(point, color)
    }
    fn draw_line<S: BackendStyle>(
        &mut self,
        from: BackendCoord,
        to: BackendCoord,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.draw_line(from, to, style)
    }
    fn draw_rect<S: BackendStyle>(
        &mut self,
        upper_left: BackendCoord,
        bottom_right: BackendCoord,
        style: &S,
        fill: bool,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.draw_rect(upper_left, bottom_right, style, fill)
    }
    fn draw_path<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        path: I,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.draw_path(path, style)
    }
    fn draw_circle<S: BackendStyle>(
        &mut self,
        center: BackendCoord,
        radius: u32,
        style: &S,
        fill: bool,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.draw_circle(center, radius, style, fill)
    }
    fn fill_polygon<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        vert: I,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.fill_polygon(vert, style)
    }
    fn blit_bitmap(
        &mut self,
        pos: BackendCoord,
        (iw, ih): (u32, u32),
        src: &[u8],
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.blit_bitmap(pos, (iw, ih), src)
    }
    fn estimate_text_size<TStyle: BackendTextStyle>(
        &self,
        text: &str,
        style: &TStyle,
    ) -> Result<(u32, u32), DrawingErrorKind<Self::ErrorType>> {
        let bold = matches!(style.style(), plotters_backend::FontStyle::Bold);
        let (w, h) = glyph_layout(text, style.size(), bold, None);
        Ok((w.max(0) as u32, h.max(0) as u32))
    }
    fn draw_text<TStyle: BackendTextStyle>(
        &mut self,
        text: &str,
        style: &TStyle,
        pos: BackendCoord,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        use plotters_backend::text_anchor::{HPos as H, VPos as V};
        let color = style.color();
        if color.alpha == 0.0 {
            return Ok(());
        }
        let bold = matches!(style.style(), plotters_backend::FontStyle::Bold);
        let (w, h) = glyph_layout(text, style.size(), bold, None);
        let anchor = style.anchor();
        let dx = match anchor.h_pos {
            H::Left => 0,
            H::Center => -w / 2,
            H::Right => -w,
        };
        let dy = match anchor.v_pos {
            V::Top => 0,
            V::Center => -h / 2,
            V::Bottom => -h,
        };
        let trans = style.transform();
        let (sw, sh) = self.inner.get_size();
        let mut pixels = Vec::new();
        glyph_layout(
            text,
            style.size(),
            bold,
            Some(&mut |x, y, cov| pixels.push((x, y, cov))),
        );
        for (x, y, cov) in pixels {
            if cov <= 0.0 {
                continue;
            }
            let (x, y) = trans.transform(x + dx, y + dy);
            let (x, y) = (pos.0 + x, pos.1 + y);
            if x >= 0 && y >= 0 && (x as u32) < sw && (y as u32) < sh {
                self.inner.draw_pixel(
                    (x, y),
                    BackendColor {
                        alpha: color.alpha * cov.min(1.0) as f64,
                        rgb: color.rgb,
                    },
                )?;
            }
        }
        Ok(())
    }
}
