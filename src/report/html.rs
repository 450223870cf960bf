//! The page's HTML: escaping, the skeleton with its inline style, sections, figures, notes,
//! PNGs as `data:` URIs and colour swatches. Nothing here refers to anything outside the page.

use base64::Engine as _;

/// One `<section>` of the page.
#[derive(Debug, Clone)]
pub(crate) struct Section {
    /// The `id` attribute (also the navigation anchor).
    pub id: &'static str,
    /// The `<h2>` text.
    pub title: &'static str,
    /// The HTML below the heading.
    pub body: String,
}

impl Section {
    pub(crate) fn new(id: &'static str, title: &'static str, body: String) -> Self {
        Self { id, title, body }
    }
}

/// The page's style: a narrow light theme, figures side by side where they fit.
const STYLE: &str = "\
body{font-family:-apple-system,'Segoe UI',Helvetica,Arial,sans-serif;margin:0 auto;\
max-width:1340px;padding:0 20px 40px;color:#222;background:#fff}\
h1{font-size:24px;margin:20px 0 6px}\
h2{font-size:19px;margin:30px 0 8px;padding-bottom:4px;border-bottom:1px solid #ddd}\
nav{font-size:14px;margin-bottom:8px}nav a{margin-right:14px;color:#1f5f9f;text-decoration:none}\
figure{margin:6px 0;max-width:100%}\
figcaption{font-size:14px;color:#444;margin-top:4px;max-width:1300px}\
svg{max-width:100%;height:auto;display:block}\
img{max-width:100%;height:auto;display:block}\
img.pixels{image-rendering:pixelated}\
.row{display:flex;flex-wrap:wrap;gap:20px;align-items:flex-start}\
.row figure{flex:0 1 auto}\
.note{font-style:italic;color:#666;margin:6px 0}\
table.figures{border-collapse:collapse;font-size:14px}\
table.figures td{padding:2px 10px;border-bottom:1px solid #eee}\
table.figures td.key{font-family:monospace;color:#333}\
table.figures td.value{text-align:right;font-variant-numeric:tabular-nums}\
.key{display:flex;align-items:center;gap:6px;margin-bottom:3px}\
.gradient{flex:1 1 auto;min-width:60px;max-width:320px;height:12px;border:1px solid #888}\
.swatch{display:inline-block;width:12px;height:12px;vertical-align:middle;margin:0 4px 0 10px}\
footer{margin-top:30px;font-size:12px;color:#888}";

/// `text` with `&`, `<`, `>`, `"` and `'` escaped, for text and attribute values alike.
pub(crate) fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            other => out.push(other),
        }
    }
    out
}

/// The whole page: title, navigation, the sections in order, a footer.
pub(crate) fn page(title: &str, sections: &[Section]) -> String {
    let title = escape(title);
    let mut out = String::new();
    out.push_str("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n");
    out.push_str(&format!(
        "<title>{title}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n"
    ));
    out.push_str(&format!("<h1>{title}</h1>\n<nav>"));
    for s in sections {
        out.push_str(&format!("<a href=\"#{}\">{}</a>", s.id, escape(s.title)));
    }
    out.push_str("</nav>\n");
    for s in sections {
        out.push_str(&format!(
            "<section id=\"{}\">\n<h2>{}</h2>\n{}\n</section>\n",
            s.id,
            escape(s.title),
            s.body
        ));
    }
    out.push_str(&format!(
        "<footer>written by reefmap {}</footer>\n</body>\n</html>\n",
        env!("CARGO_PKG_VERSION")
    ));
    out
}

/// A `<figure>` of `content` (HTML, e.g. an inline SVG) with `caption` (HTML).
pub(crate) fn figure(content: &str, caption: &str) -> String {
    figure_with("", content, caption)
}

/// [`figure`] with extra attributes on the `<figure>` tag (e.g. `data-rmse-m="..."`).
pub(crate) fn figure_with(attributes: &str, content: &str, caption: &str) -> String {
    let space = if attributes.is_empty() { "" } else { " " };
    format!("<figure{space}{attributes}>\n{content}\n<figcaption>{caption}</figcaption>\n</figure>")
}

/// [`figure`] as wide as its content, `width` pixels (at most the page's width), so that a
/// long caption wraps below an image instead of widening the figure.
pub(crate) fn figure_of_width(width: u32, content: &str, caption: &str) -> String {
    figure_with(&format!("style=\"width:{width}px\""), content, caption)
}

/// A one-line note (plain text, escaped) where a section has nothing to show.
pub(crate) fn note(text: &str) -> String {
    format!("<p class=\"note\">{}</p>", escape(text))
}

/// Pieces of HTML side by side, wrapping where the page is too narrow.
pub(crate) fn row(items: &[String]) -> String {
    format!("<div class=\"row\">\n{}\n</div>", items.join("\n"))
}

/// A PNG as a `data:` URI.
pub(crate) fn png_data_uri(png: &[u8]) -> String {
    format!(
        "data:image/png;base64,{}",
        base64::engine::general_purpose::STANDARD.encode(png)
    )
}

/// An `<img>` of a PNG at its size in pixels; `class` e.g. `pixels` for nearest-neighbour
/// scaling.
pub(crate) fn png_img(png: &[u8], width: u32, height: u32, alt: &str, class: &str) -> String {
    format!(
        "<img class=\"{class}\" width=\"{width}\" height=\"{height}\" alt=\"{}\" src=\"{}\">",
        escape(alt),
        png_data_uri(png)
    )
}

/// A CSS colour from RGB channels.
pub(crate) fn css_rgb(rgb: [u8; 3]) -> String {
    format!("#{:02x}{:02x}{:02x}", rgb[0], rgb[1], rgb[2])
}

/// A horizontal CSS gradient of `stops` (left to right), between the labels `lo` and `hi`:
/// the key of a colormap.
pub(crate) fn gradient_key(stops: &[[u8; 3]], lo: &str, hi: &str) -> String {
    let colours: Vec<String> = stops.iter().map(|c| css_rgb(*c)).collect();
    format!(
        "<span class=\"key\"><span>{}</span><span class=\"gradient\" \
         style=\"background:linear-gradient(to right,{})\"></span><span>{}</span></span>",
        escape(lo),
        colours.join(","),
        escape(hi)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escapes_markup_and_quotes() {
        assert_eq!(
            escape("a<b> & \"c\" 'd'"),
            "a&lt;b&gt; &amp; &quot;c&quot; &#39;d&#39;"
        );
        assert_eq!(escape("plain"), "plain");
    }

    #[test]
    fn page_has_sections_in_order_and_an_escaped_title() {
        let sections = [
            Section::new("one", "One", "<p>1</p>".into()),
            Section::new("two", "Two", "<p>2</p>".into()),
        ];
        let page = page("run <x>", &sections);
        assert!(page.contains("<title>run &lt;x&gt;</title>"));
        let one = page.find("<section id=\"one\">").unwrap();
        let two = page.find("<section id=\"two\">").unwrap();
        assert!(one < two);
        assert!(!page.contains("http"));
    }

    #[test]
    fn data_uri_is_base64_png() {
        assert_eq!(png_data_uri(b"abc"), "data:image/png;base64,YWJj");
        assert_eq!(css_rgb([255, 0, 16]), "#ff0010");
    }
}
